// Parameter declarations of cartesian_compliance_controller and the bases it builds on, copied from
// https://github.com/fzi-forschungszentrum-informatik/cartesian_controllers (BSD-3-Clause, Copyright 2019 FZI
// Research Center for Information Technology), commit f53f798029ea5e05993e8a5d1736c713379af0e2: only the
// declaring lines, each under its file, for tests/test_deployed_fzi.py.
// cartesian_controller_base/src/cartesian_controller_base.cpp
auto_declare<std::string>("ik_solver", "forward_dynamics");
auto_declare<std::string>("robot_description", "");
auto_declare<std::string>("robot_base_link", "");
auto_declare<std::string>("end_effector_link", "");
auto_declare<std::vector<std::string>>("joints", std::vector<std::string>());
auto_declare<std::vector<std::string>>("command_interfaces", std::vector<std::string>());
auto_declare<double>("solver.error_scale", 1.0);
auto_declare<int>("solver.iterations", 1);
auto_declare<bool>("solver.publish_state_feedback", false);
// cartesian_controller_base/include/cartesian_controller_base/ForwardDynamicsSolver.h
const std::string m_params = "solver/forward_dynamics";  ///< namespace for parameter access
// cartesian_controller_base/src/ForwardDynamicsSolver.cpp
m_min = nh->declare_parameter<double>(m_params + "/link_mass", 0.1);
// cartesian_controller_base/src/SpatialPDController.cpp
std::string gains_config = "pd_gains";
m_pd_controllers[0].init(gains_config + ".trans_x", handle);
m_pd_controllers[1].init(gains_config + ".trans_y", handle);
m_pd_controllers[2].init(gains_config + ".trans_z", handle);
m_pd_controllers[3].init(gains_config + ".rot_x", handle);
m_pd_controllers[4].init(gains_config + ".rot_y", handle);
m_pd_controllers[5].init(gains_config + ".rot_z", handle);
// cartesian_controller_base/src/PDController.cpp
return m_handle->declare_parameter<double>(s, 0.0);
auto_declare(m_params + ".p");
auto_declare(m_params + ".d");
// cartesian_force_controller/src/cartesian_force_controller.cpp
auto_declare<std::string>("ft_sensor_ref_link", "");
auto_declare<bool>("hand_frame_control", true);
// cartesian_compliance_controller/src/cartesian_compliance_controller.cpp
auto_declare<std::string>("compliance_ref_link", "");
constexpr double default_lin_stiff = 500.0;
constexpr double default_rot_stiff = 50.0;
auto_declare<double>("stiffness.trans_x", default_lin_stiff);
auto_declare<double>("stiffness.trans_y", default_lin_stiff);
auto_declare<double>("stiffness.trans_z", default_lin_stiff);
auto_declare<double>("stiffness.rot_x", default_rot_stiff);
auto_declare<double>("stiffness.rot_y", default_rot_stiff);
auto_declare<double>("stiffness.rot_z", default_rot_stiff);
