# diffforce: tuned gains of panda_press_franka_sensed for franka_example_controllers' cartesian_impedance_example_controller
# load with: rosparam load this.yaml (before spawning the controller)
# NOTE: filter_params = 0.0009702067631381638 differs from the compiled-in 0.005 of cartesian_impedance_example_controller.h: set it there and rebuild
cartesian_impedance_example_controller:
  type: franka_example_controllers/CartesianImpedanceExampleController
  arm_id: panda
  joint_names:
    - panda_joint1
    - panda_joint2
    - panda_joint3
    - panda_joint4
    - panda_joint5
    - panda_joint6
    - panda_joint7
  dynamic_reconfigure_compliance_param_node:
    translational_stiffness: 399.9999999999999
    rotational_stiffness: 9.692055311166474
    nullspace_stiffness: 0.8421886065642765
