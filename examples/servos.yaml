# LX-16A servo bus of the LocoHarv-3 dual arm: the bus linker's port, the link parameters, and
# the calibration of every servo (docs/hardware.md, "Calibration procedure").
#
#   ticks = offset + direction * ticks_per_rad * q        (q: joint angle [rad])
#
# offset [ticks] is the servo position at joint angle zero; direction is -1 for a mirrored servo;
# ticks_per_rad is 1000 / 240° = 238.73 for a direct drive; limits [rad] narrow the joint's design
# limits (robot/dual_arm_constants.py) further. The first joint of each arm is driven by two
# servos in tandem, mounted face to face (opposite directions): ids 1+2 (left_j1), 7+8 (right_j1).
# The offsets below are the nominal assembly values; replace them with the measured ones.
port: /dev/ttyUSB0
baudrate: 115200
timeout_s: 0.05     # reply timeout per attempt [s]
retries: 2          # further attempts before a servo is reported faulty
limit_policy: refuse   # refuse | clip: what to do with a command outside the limits
servos:
  # Left arm: 4 revolute joints + the pincher's rack-and-pinion.
  - {id: 1, joint: left_j1, offset: 166, direction: 1, ticks_per_rad: 238.73, limits: [-0.6, 3.4]}
  - {id: 2, joint: left_j1, offset: 834, direction: -1, ticks_per_rad: 238.73, limits: [-0.6, 3.4]}
  - {id: 3, joint: left_j2, offset: 500, direction: 1, ticks_per_rad: 238.73, limits: [-1.6, 1.6]}
  - {id: 4, joint: left_j3, offset: 500, direction: 1, ticks_per_rad: 238.73, limits: [-2.0, 2.0]}
  - {id: 5, joint: left_j4, offset: 500, direction: 1, ticks_per_rad: 238.73, limits: [-2.0, 2.0]}
  - {id: 6, joint: pincher, offset: 100, direction: 1, ticks_per_rad: 238.73, limits: [0.0, 2.9]}
  # Right arm: 3 revolute joints + the rotary cage (finger closing and roll ring).
  - {id: 7, joint: right_j1, offset: 834, direction: 1, ticks_per_rad: 238.73, limits: [-3.4, 0.6]}
  - {id: 8, joint: right_j1, offset: 166, direction: -1, ticks_per_rad: 238.73, limits: [-3.4, 0.6]}
  - {id: 9, joint: right_j2, offset: 500, direction: 1, ticks_per_rad: 238.73, limits: [-1.6, 1.6]}
  - {id: 10, joint: right_j3, offset: 500, direction: 1, ticks_per_rad: 238.73, limits: [-2.0, 2.0]}
  - {id: 11, joint: cage, offset: 303, direction: 1, ticks_per_rad: 238.73, limits: [-1.05, 2.7]}
  - {id: 12, joint: roll, offset: 500, direction: 1, ticks_per_rad: 238.73, limits: [-2.0944, 2.0944]}
