controller: ImpedanceGains
scenario: panda_press_table
task: panda_press_robust
gains:
  k_t1:
    value: 809.3329955282575
    unit: N/m
    meaning: translational stiffness, along t1
    tuned: true
  k_t2:
    value: 799.944456340074
    unit: N/m
    meaning: translational stiffness, along t2
    tuned: true
  k_n:
    value: 987.8474942081989
    unit: N/m
    meaning: translational stiffness, along n
    tuned: true
  k_r_t1:
    value: 39.992317761566696
    unit: N m/rad
    meaning: rotational stiffness, along t1
    tuned: true
  k_r_t2:
    value: 39.43293767055984
    unit: N m/rad
    meaning: rotational stiffness, along t2
    tuned: true
  k_r_n:
    value: 39.99997113663217
    unit: N m/rad
    meaning: rotational stiffness, along n
    tuned: true
  zeta_t:
    value: 1.250888410459748
    unit: ''
    meaning: damping ratio of the translational axes
    tuned: true
  zeta_r:
    value: 0.9894104171158411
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
    value: 0.5997439760150355
    unit: ''
    meaning: force loop, proportional
    tuned: true
  kf_i:
    value: 10.639577365932526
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
  initial: 61.71820070165064
  final: 31.73325454307528
stability:
  margin: spectral_radius
  stable_below: 1.0
  plants:
  - k_e: 2000.0
    offset: 0.43028
    payload: 0.0
    spectral_radius: 0.9977690123269329
    damping_ratio: 0.395740763745472
    natural_frequency: 5.643795732760765
    stable: true
  - k_e: 200000.0
    offset: 0.43028
    payload: 1.0
    spectral_radius: 0.9978398730979073
    damping_ratio: 0.3929494828437711
    natural_frequency: 5.503158639721812
    stable: true
  - k_e: 2000.0
    offset: 0.45028
    payload: 1.0
    spectral_radius: 0.9978100350655397
    damping_ratio: 0.3942172384012502
    natural_frequency: 5.5613154394356
    stable: true
  - k_e: 200000.0
    offset: 0.45028
    payload: 0.0
    spectral_radius: 0.9977046333318978
    damping_ratio: 0.4009781081080634
    natural_frequency: 5.730998809819598
    stable: true
  - k_e: 20000.0
    offset: 0.44028
    payload: 0.0
    spectral_radius: 0.9977301565637994
    damping_ratio: 0.3991235947276552
    natural_frequency: 5.693533195482518
    stable: true
  - k_e: 20000.0
    offset: 0.44028
    payload: 1.0
    spectral_radius: 0.9978181140795621
    damping_ratio: 0.39449846165771724
    natural_frequency: 5.536826917907699
    stable: true
  stable_ranges:
    k_e:
      training:
      - 2000.0
      - 200000.0
      stable:
      - null
      - 683977.011070665
    offset:
      training:
      - 0.43028
      - 0.45028
      stable:
      - null
      - 0.5163828390321878
    payload:
      training:
      - 0.0
      - 1.0
      stable:
      - null
      - null
warnings: []
