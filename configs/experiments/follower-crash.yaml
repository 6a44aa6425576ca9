# A follower's process is killed (SIGKILL) at 30 s; the world keeps its body as a stopped
# obstacle, its neighbours leave it out, the rest of the formation goes on. Runs as a fleet of
# processes (the nemesis needs real processes); `--engine sim` replays the same run in-process.
name: follower-crash
base: ../paper-4-agents.yaml
engine: fleet
set: {duration: 80, on_robot_loss.action: continue, on_robot_loss.command: "${command}"}
sweep: {command: [stop, hold]}
metrics: [final_formation_spread, leader_tracking_error_final, min_clearance, collisions]
magnitude: command
process_events:
  - {action: kill, robot: r3, at: 30}
