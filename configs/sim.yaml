# Sim module (sim/node.py). World and vehicle are files of their own (configs/worlds, configs/vehicle).
world: worlds/default.yaml
vehicle: vehicle/warthog.yaml
seed: 0
mode: auto                 # auto: lockstep when launched in lockstep, else realtime | lockstep | realtime | freerun
control_period_s: 0.05     # one tick = one control period (20 Hz, the MPPI rate)
physics_rate_hz: 200.0
perception: realistic      # realistic: segmentation (camera + lidar views, errors, occlusion; sim/segmentation)
                           # ideal: the true classes of a 40 m square around the robot (sim/patch, the paper's
                           # setting; the same as patch) | lidar | patch | both | none
                           # (match mapping.yaml node.source: segmentation for realistic, patch for ideal)
start: []                  # [x, y, yaw] in the world; [] = the world's spawn pose (training area)
driver: false              # true: the data-collection driver drives (wheel commands are ignored)
duration_s: 0.0            # exit after this much sim time; 0 = run until stopped
participants: []           # lockstep: wait for these modules before tick 1 (the launch's lockstep modules)
participant_timeout_s: 60.0
lockstep_timeout_s: 10.0   # a participant later than this is reported, and the sim steps on
command_timeout_s: 0.5     # no wheel command for this long → wheels stop (a robot's watchdog)
truth_map_period_s: 5.0    # ground-truth semantic map and bushes (for views, plots, ground-truth mapping)
realtime_rate: 1.0         # realtime mode: sim seconds per wall second
gnss: ""                   # absolute fixes on sim/gnss: "" = the vehicle file's mode (none) | none | standard | rtk
gui: false                 # open the pybullet window (needs a display)
