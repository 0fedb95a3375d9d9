"""Laws of controllers deployed on robots, as their packages implement them (docs/deployed.md), and
the parameter files the robot loads for them (`ros_parameters`, written by `diffforce tune`).

- franka.py: franka_example_controllers' cartesian_impedance_example_controller (ROS 1 rosparam file);
- mayr.py: Mayr et al.'s cartesian_impedance_controller (ROS 2 controller_manager file);
- fzi.py: FZI's cartesian_compliance_controller with the forward-dynamics solver (ROS 2 file).

control/laws.py registers each law.
"""
from diffforce.control.deployed.franka import (  # noqa: F401
    FRANKA_CONTROLLER,
    FRANKA_DELTA_TAU_MAX,
    FRANKA_FILTER_PARAMS,
    FRANKA_NULLSPACE_START,
    FRANKA_PINV_DAMPING,
    FRANKA_RECONFIGURE,
    FRANKA_RECONFIGURE_NODE,
    FRANKA_TYPE,
    FrankaCartesianImpedance,
    FrankaCartesianImpedanceGains,
    FrankaState,
    _franka_init,
    _franka_targets,
    franka_command,
    franka_files,
    franka_gains,
    quat_from_matrix,
    quat_mul,
    read_franka_parameters,
    slerp,
)
from diffforce.control.deployed.fzi import (  # noqa: F401
    FZI_CONTROLLER,
    FZI_DECLARED,
    FZI_REQUIRED,
    FziCartesianCompliance,
    FziCartesianComplianceGains,
    FziState,
    _fzi_init,
    fzi_command,
    fzi_files,
    fzi_gains,
    read_fzi_parameters,
    servo_torque,
    virtual_arm,
)
from diffforce.control.deployed.mayr import (  # noqa: F401
    MAYR_CONTROLLER,
    MAYR_DECLARED,
    MAYR_REQUIRED,
    MayrCartesianImpedance,
    MayrCartesianImpedanceGains,
    MayrState,
    _mayr_init,
    filter_step,
    mayr_command,
    mayr_files,
    mayr_gains,
    read_mayr_parameters,
    rotation_vector,
)

EXPORTS = {FrankaCartesianImpedanceGains: franka_files, MayrCartesianImpedanceGains: mayr_files,
           FziCartesianComplianceGains: fzi_files}  # by the gains' type: a deployed law's parameter files


def ros_parameters(scn) -> dict | None:
    """{file name: YAML text} the deployed law of scn's gains loads on the robot; None for other laws."""
    export = EXPORTS.get(type(scn.gains))
    return None if export is None else export(scn)
