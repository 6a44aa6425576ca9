# A follower's process is frozen (SIGSTOP) at 30 s and thawed (SIGCONT) 5 or 20 s later. The
# fleet notices the freeze when the robot's lease runs out; thawed, the robot rebuilds its
# session and rejoins with the memory it had when frozen (unlike a restart). Runs as a fleet of
# processes; `--engine sim` replays the same runs in-process.
name: follower-freeze
base: ../paper-4-agents.yaml
engine: fleet
set: {duration: 80, on_robot_loss.action: continue, on_robot_loss.command: hold,
      on_robot_loss.hold_s: 1.0}
sweep: {thaw_at: [35, 50]}
metrics: [final_formation_spread, leader_tracking_error_final, min_clearance, collisions]
magnitude: thaw_at
process_events:
  - {action: freeze, robot: r3, at: 30}
  - {action: thaw, robot: r3, at: "${thaw_at}"}
