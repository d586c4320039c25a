# Overlay: the nominal vehicle of Table 3 / Fig. 5 — centre of mass at the centre of rotation (h = 0).
sim:
  plant:
    com_roll_z: 0.0
    com_roll_y: 0.0
    com_pitch_z: 0.0
    com_pitch_x: 0.0
vehicle:
  com_torque_rads2: [0.0, 0.0, 0.0, 0.0]   # what the stack knows of it (the reach-time bound (15))
