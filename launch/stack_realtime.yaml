# stack.yaml paced by the wall clock, as on the robot; the recorder is left out.
include: stack.yaml
time: realtime
remove: [recorder]
