controller: FrankaCartesianImpedanceGains
scenario: panda_press_franka_sensed
task: panda_press_franka_sensed
gains:
  translational_stiffness:
    value: 399.9999999999999
    unit: N/m
    meaning: Cartesian translational stiffness (damping 2√K)
    tuned: true
  rotational_stiffness:
    value: 10.387370871069702
    unit: N m/rad
    meaning: Cartesian rotational stiffness, on the error quaternion's vector part
      (damping 2√K)
    tuned: true
  nullspace_stiffness:
    value: 0.5387605118896545
    unit: N m/rad
    meaning: null-space stiffness toward the posture (damping 2√K)
    tuned: true
  filter_params:
    value: 0.0009618476240663127
    unit: ''
    meaning: first-order filter of set-point and stiffness, per period
    tuned: true
  delta_tau_max:
    value: 1.0
    unit: N m
    meaning: largest change of the commanded torque per period
    tuned: false
model:
  k_e_model: 20000.0
  offset_model: 0.4402820523028393
training_plants:
- k_e: 5000.0
  offset: 0.43528
  seed: 0.0
- k_e: 50000.0
  offset: 0.43528
  seed: 0.0
- k_e: 5000.0
  offset: 0.44528
  seed: 0.0
- k_e: 50000.0
  offset: 0.44528
  seed: 0.0
- k_e: 5000.0
  offset: 0.43528
  seed: 1.0
- k_e: 50000.0
  offset: 0.43528
  seed: 1.0
- k_e: 5000.0
  offset: 0.44528
  seed: 1.0
- k_e: 50000.0
  offset: 0.44528
  seed: 1.0
loss:
  initial: 60496.8832673585
  final: 15.391832326508665
stability:
  margin: spectral_radius
  stable_below: 1.0
  units:
    spectral_radius: '1'
    damping_ratio: '1'
    natural_frequency: rad/s
    k_e: N/m
    offset: m
    seed: ''
  plants:
  - k_e: 5000.0
    offset: 0.43528
    seed: 0.0
    spectral_radius: 0.999819539466716
    damping_ratio: 1.0
    natural_frequency: 0.1804768182452827
    stable: true
  - k_e: 50000.0
    offset: 0.43528
    seed: 0.0
    spectral_radius: 0.9998314234500102
    damping_ratio: 1.0
    natural_frequency: 0.1685907606134849
    stable: true
  - k_e: 5000.0
    offset: 0.44528
    seed: 0.0
    spectral_radius: 0.999879910233652
    damping_ratio: 1.0
    natural_frequency: 0.12009697770136685
    stable: true
  - k_e: 50000.0
    offset: 0.44528
    seed: 0.0
    spectral_radius: .nan
    damping_ratio: .nan
    natural_frequency: .nan
    stable: null
  - k_e: 5000.0
    offset: 0.43528
    seed: 1.0
    spectral_radius: 0.9998195629456396
    damping_ratio: 1.0
    natural_frequency: 0.18045333508419148
    stable: true
  - k_e: 50000.0
    offset: 0.43528
    seed: 1.0
    spectral_radius: 0.9998314452108978
    damping_ratio: 1.0
    natural_frequency: 0.16856899605708053
    stable: true
  - k_e: 5000.0
    offset: 0.44528
    seed: 1.0
    spectral_radius: 0.9998799216895576
    damping_ratio: 1.0
    natural_frequency: 0.12008552041986167
    stable: true
  - k_e: 50000.0
    offset: 0.44528
    seed: 1.0
    spectral_radius: .nan
    damping_ratio: .nan
    natural_frequency: .nan
    stable: null
  ranges:
    k_e:
      unit: N/m
      training:
      - 5000.0
      - 50000.0
      status: unknown
      stable_from: below the searched range (50 N/m)
      stable_to: beyond the searched range (5e+06 N/m)
      searched:
      - 50.0
      - 5000000.0
      log: true
    offset:
      unit: m
      training:
      - 0.43528
      - 0.44528
      status: stable
      stable_from: below the searched range (-0.5647 m)
      stable_to: beyond the searched range (1.445 m)
      searched:
      - -0.56472
      - 1.44528
      log: false
warnings:
- 'the linearised loop has no fixed point found on a training plant (k_e=50000, offset=0.44528,
  seed=0): its stability is unknown, not shown'
- 'the linearised loop has no fixed point found on a training plant (k_e=50000, offset=0.44528,
  seed=1): its stability is unknown, not shown'
- 'the stability over the training range of k_e is unknown: no fixed point found at
  some k_e in it'
