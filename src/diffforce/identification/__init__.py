"""Models from the robot's own logs (`diffforce identify`, docs/identify.md): the arm's inertials,
friction, offsets and armature by inverse-dynamics regression, the surface's spring from a contact
segment, with standard errors.

    logs.py       reading and checking CSV/Parquet logs, segments at gaps, training/validation
    smoothing.py  the zero-phase local-polynomial differentiator (q̇, q̈ from the log)
    inertia.py    the log-Cholesky parametrisation of a link's inertial (physical by construction)
    arm.py        the regression through RNEA, Levenberg–Marquardt, standard errors
    surface.py    k_e, b_e and the plane's offset from the logged force
    urdf_out.py   the identified URDF
    command.py    the command, its config, the outputs and figure
"""
