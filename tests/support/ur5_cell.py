"""A UR5 cell as a scenario file's text (joint PD at its ready pose over a table, 0.1 s): the
base the scenario-file tests edit one key of."""

UR5_CELL = """[robot]
description = "ur_description/urdf/ur5_robot.urdf"
end_link = "tool0"
q0 = [0.0, -1.5707963267948966, 1.5707963267948966, -1.5707963267948966, -1.5707963267948966, 0.0]
armature = 0.1
[robot.tool]
length = 0.1
[surface]
type = "table"
clearance = 0.05
k_e = 20000.0
[controller]
law = "joint_pd"
[controller.gains]
kp = [1500.0, 1500.0, 1000.0, 200.0, 200.0, 100.0]
kd = [100.0, 100.0, 80.0, 20.0, 20.0, 10.0]
[horizon]
duration = 0.1
dt = 0.002
"""
