controller: ImpedanceGains
scenario: panda_press_table
task: panda_press_robust
gains:
  k_t1:
    value: 806.944746495891
    unit: N/m
    meaning: translational stiffness, along t1
    tuned: true
  k_t2:
    value: 800.0022328455573
    unit: N/m
    meaning: translational stiffness, along t2
    tuned: true
  k_n:
    value: 734.5846975925178
    unit: N/m
    meaning: translational stiffness, along n
    tuned: true
  k_r_t1:
    value: 40.00053585070926
    unit: N m/rad
    meaning: rotational stiffness, along t1
    tuned: true
  k_r_t2:
    value: 40.05300053584215
    unit: N m/rad
    meaning: rotational stiffness, along t2
    tuned: true
  k_r_n:
    value: 40.00003396869791
    unit: N m/rad
    meaning: rotational stiffness, along n
    tuned: true
  zeta_t:
    value: 2.3873867612655517
    unit: ''
    meaning: damping ratio of the translational axes
    tuned: true
  zeta_r:
    value: 1.002717343813904
    unit: ''
    meaning: damping ratio of the rotational axes
    tuned: true
  k_null:
    value: 5.0
    unit: N m/rad
    meaning: null-space stiffness toward the posture
    tuned: false
  d_null:
    value: 2.0
    unit: N m s/rad
    meaning: null-space damping
    tuned: false
  kf_p:
    value: 0.498992082169696
    unit: ''
    meaning: force loop, proportional
    tuned: true
  kf_i:
    value: 8.942225815292193
    unit: 1/s
    meaning: force loop, integral
    tuned: true
model:
  k_e_model: 20000.0
  offset_model: 0.4402820523028393
  payload_model: 0.5
training_plants:
- k_e: 2000.0
  offset: 0.43028
  payload: 0.0
- k_e: 200000.0
  offset: 0.43028
  payload: 1.0
- k_e: 2000.0
  offset: 0.45028
  payload: 1.0
- k_e: 200000.0
  offset: 0.45028
  payload: 0.0
- k_e: 20000.0
  offset: 0.44028
  payload: 0.0
- k_e: 20000.0
  offset: 0.44028
  payload: 1.0
loss:
  initial: 70.19819968121232
  final: 41.12259257458759
stability:
  margin: spectral_radius
  stable_below: 1.0
  units:
    spectral_radius: '1'
    damping_ratio: '1'
    natural_frequency: rad/s
    k_e: N/m
    offset: m
    payload: kg
  plants:
  - k_e: 2000.0
    offset: 0.43028
    payload: 0.0
    spectral_radius: 0.9968151537569432
    damping_ratio: 0.5028918091977232
    natural_frequency: 6.343170840174583
    stable: true
  - k_e: 200000.0
    offset: 0.43028
    payload: 1.0
    spectral_radius: 0.9968836095469166
    damping_ratio: 0.5077640885465431
    natural_frequency: 6.147060378107896
    stable: true
  - k_e: 2000.0
    offset: 0.45028
    payload: 1.0
    spectral_radius: 0.9968576182109888
    damping_ratio: 0.5046524056482407
    natural_frequency: 6.2366282278524015
    stable: true
  - k_e: 200000.0
    offset: 0.45028
    payload: 0.0
    spectral_radius: 0.9967584043949469
    damping_ratio: 0.5068972608307006
    natural_frequency: 6.40536299724287
    stable: true
  - k_e: 20000.0
    offset: 0.44028
    payload: 0.0
    spectral_radius: 0.996779688750332
    damping_ratio: 0.5063751434005943
    natural_frequency: 6.369798464458367
    stable: true
  - k_e: 20000.0
    offset: 0.44028
    payload: 1.0
    spectral_radius: 0.996863548683784
    damping_ratio: 0.5080589248624412
    natural_frequency: 6.183102264202523
    stable: true
  ranges:
    k_e:
      unit: N/m
      training:
      - 2000.0
      - 200000.0
      status: stable
      stable_from: below the searched range (20 N/m)
      stable_to: 1391752.8745738044
      searched:
      - 20.0
      - 20000000.0
      log: true
    offset:
      unit: m
      training:
      - 0.43028
      - 0.45028
      status: stable
      stable_from: below the searched range (-0.5697 m)
      stable_to: beyond the searched range (1.45 m)
      searched:
      - -0.56972
      - 1.45028
      log: false
    payload:
      unit: kg
      training:
      - 0.0
      - 1.0
      status: stable
      stable_from: below the searched range (0 kg)
      stable_to: beyond the searched range (2 kg)
      searched:
      - 0.0
      - 2.0
      log: false
warnings: []
