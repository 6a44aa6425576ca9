# A follower's process is killed (SIGKILL) at 30 s and restarted at 50 s; meanwhile the world
# keeps its body (stopped, or holding its last command for a second), its neighbours leave it
# out and the rest of the formation goes on; restarted, it rejoins. Runs as a fleet of processes
# (the nemesis needs real processes); `--engine sim` replays the same runs in-process.
name: follower-crash
base: ../paper-4-agents.yaml
engine: fleet
set: {duration: 80, on_robot_loss.action: continue, on_robot_loss.command: "${command}"}
sweep: {command: [stop, hold]}
metrics: [final_formation_spread, leader_tracking_error_final, min_clearance, collisions]
magnitude: command
process_events:
  - {action: kill, robot: r3, at: 30}
  - {action: restart, robot: r3, at: 50}
