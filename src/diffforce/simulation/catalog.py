"""The built-in scenarios by name, with what each is and where it comes from in the seed: known
without building any (nothing here imports JAX), so that `diffforce --help`, `diffforce scenarios`
and the parsers answer at once. Each name is a function of the same name in library.py (the seed's
planar arms) or robots.py (URDF arms); a test keeps the two in step."""

PLANAR = {
    "stiffness_slanted": "Ex. 9.2-3, Fig. 9.2.7: stiffness control on the 45° plane, v_d = 3 m, f_d = 2 N",
    "hybrid_slanted": "Ex. 9.3-1, Fig. 9.3.2: hybrid control on the 45° plane, v_d = sin t, f_d = 1 - e^-t",
    "hybrid_wall": "Sec. 9.3, Fig. 9.3.1: hybrid control on the wall q1 = 3, v_d = sin t, f_d = 1 - e^-t",
    "stiffness_ellipse": "Ex. 9.2-2 + Table 9.2.1: stiffness control on the ellipse, point at 20°, 2 N",
    "hybrid_ellipse": "Ex. 9.2-2 + Table 9.3.1: hybrid control on the ellipse, v_d = 0.5 sin t, f_d = 1 - e^-t",
    "revolute_stiffness_slanted": "revolute two-link arm, stiffness control on the 45° line through (1, 0), v_d = 1.1 m, f_d = 2 N",
    "revolute_hybrid_slanted": "revolute two-link arm, hybrid control on the 45° line, v_d = 1 + 0.5 sin t, f_d = 1 - e^-t",
    "revolute_hybrid_wall": "revolute two-link arm, hybrid control on the wall x = 1.2 m, v_d = 0.3 + sin t, f_d = 1 - e^-t",
    "revolute_stiffness_ellipse": "revolute two-link arm, stiffness control inside the ellipse x²/1.5² + y²/0.75² = 1, point at 20°, 2 N",
}

ROBOTS = {
    "panda_hold": "Panda, joint PD + gravity compensation, back to the ready pose from 0.2 rad off (free motion)",
    "panda_touch_table": "Panda, joint PD + gravity compensation to a pose 2 cm below the table: comes to rest on it",
    "panda_press_table": "Panda, Cartesian impedance + PI force loop, from 5 cm above the table to 10 N",
    "panda_press_shaped": "Panda, the press's impedance with inertia shaping (6 kg, 0.25 kg m² on every task axis), to 10 N",
    "panda_press_stiff": "Panda, the impedance press on a stiff table (k_e = 5·10⁵ N/m: wood, steel), to 10 N",
    "panda_wipe_table": "Panda, operational-space hybrid control: a 10 cm circle at 0.25 Hz on the table at 5 N",
    "panda_wipe_friction": "Panda, the hybrid wipe on a table with Coulomb friction, μ = 0.3 (a probe on wood or steel)",
    "panda_wipe_impedance": "Panda, Cartesian impedance + PI force loop: the same circle at 5 N",
    "ur5_hold": "UR5, joint PD + gravity compensation, back to the ready pose from 0.2 rad off (free motion)",
    "ur5_touch_table": "UR5, joint PD + gravity compensation to a pose 2 cm below the table: comes to rest on it",
    "ur5_push_wall": "UR5, admittance at 500 Hz around its joint servo, pushing a wall 4 cm ahead with 20 N",
}

ALL = {**PLANAR, **ROBOTS}
