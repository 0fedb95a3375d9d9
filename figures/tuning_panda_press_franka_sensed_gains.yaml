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
    value: 9.692055311166474
    unit: N m/rad
    meaning: Cartesian rotational stiffness, on the error quaternion's vector part
      (damping 2√K)
    tuned: true
  nullspace_stiffness:
    value: 0.8421886065642765
    unit: N m/rad
    meaning: null-space stiffness toward the posture (damping 2√K)
    tuned: true
  filter_params:
    value: 0.0009702067631381638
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
  initial: 60496.88326735902
  final: 15.378476523151683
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
    spectral_radius: 0.9998176458411361
    damping_ratio: 1.0
    natural_frequency: 0.18237078740509835
    stable: true
  - k_e: 50000.0
    offset: 0.43528
    seed: 0.0
    spectral_radius: 0.9998296811538676
    damping_ratio: 1.0
    natural_frequency: 0.17033335203417196
    stable: true
  - k_e: 5000.0
    offset: 0.44528
    seed: 0.0
    spectral_radius: 0.9998791283865291
    damping_ratio: 1.0
    natural_frequency: 0.12087891903301957
    stable: true
  - k_e: 50000.0
    offset: 0.44528
    seed: 0.0
    spectral_radius: 0.9998871558256093
    damping_ratio: 1.0
    natural_frequency: 0.11285054177359109
    stable: true
  - k_e: 5000.0
    offset: 0.43528
    seed: 1.0
    spectral_radius: 0.9998176656342781
    damping_ratio: 1.0
    natural_frequency: 0.18235099065325994
    stable: true
  - k_e: 50000.0
    offset: 0.43528
    seed: 1.0
    spectral_radius: 0.9998296994059797
    damping_ratio: 1.0
    natural_frequency: 0.1703150968130864
    stable: true
  - k_e: 5000.0
    offset: 0.44528
    seed: 1.0
    spectral_radius: 0.9998791379083647
    damping_ratio: 1.0
    natural_frequency: 0.1208693960464639
    stable: true
  - k_e: 50000.0
    offset: 0.44528
    seed: 1.0
    spectral_radius: 0.9998871645651553
    damping_ratio: 1.0
    natural_frequency: 0.11284180124133533
    stable: true
  ranges:
    k_e:
      unit: N/m
      training:
      - 5000.0
      - 50000.0
      status: stable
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
warnings: []
