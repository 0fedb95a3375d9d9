# From https://github.com/frankaemika/franka_ros (Apache-2.0, Copyright (c) Franka Robotics GmbH), commit
# c11f000c2737acc22ed8dfeff40555b2644a4294, file franka_example_controllers/config/franka_example_controllers.yaml:
# only the cartesian_impedance_example_controller entry, for tests/test_deployed.py.
cartesian_impedance_example_controller:
    type: franka_example_controllers/CartesianImpedanceExampleController
    arm_id: $(arg arm_id)
    joint_names:
        - $(arg arm_id)_joint1
        - $(arg arm_id)_joint2
        - $(arg arm_id)_joint3
        - $(arg arm_id)_joint4
        - $(arg arm_id)_joint5
        - $(arg arm_id)_joint6
        - $(arg arm_id)_joint7

