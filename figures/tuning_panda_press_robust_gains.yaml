controller: ImpedanceGains
scenario: panda_press_table
task: panda_press_robust
gains:
  k_t1:
    value: 2117.6681178802783
    unit: N/m
    meaning: translational stiffness, along t1
    tuned: true
  k_t2:
    value: 12476.45584008002
    unit: N/m
    meaning: translational stiffness, along t2
    tuned: true
  k_n:
    value: 4576.146717706504
    unit: N/m
    meaning: translational stiffness, along n
    tuned: true
  k_r_t1:
    value: 29.34651862995677
    unit: N m/rad
    meaning: rotational stiffness, along t1
    tuned: true
  k_r_t2:
    value: 277.0506266581471
    unit: N m/rad
    meaning: rotational stiffness, along t2
    tuned: true
  k_r_n:
    value: 49.6174514207851
    unit: N m/rad
    meaning: rotational stiffness, along n
    tuned: true
  zeta_t:
    value: 2.0350090146586264
    unit: ''
    meaning: damping ratio of the translational axes
    tuned: true
  zeta_r:
    value: 9.651771649814803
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
    value: 10.913153132241534
    unit: ''
    meaning: force loop, proportional
    tuned: true
  kf_i:
    value: 56.381685453910734
    unit: 1/s
    meaning: force loop, integral
    tuned: true
  f_gate:
    value: 0.5
    unit: N
    meaning: 'the force integral''s contact gate: it opens linearly over the first
      f_gate newtons of contact (0: at the first sample in contact, a switch)'
    tuned: false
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
  initial: 70.20276558156975
  final: 15.287411317390465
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
    spectral_radius: 0.9991925286453643
    damping_ratio: 1.0
    natural_frequency: 0.8077975352294143
    stable: true
  - k_e: 200000.0
    offset: 0.43028
    payload: 1.0
    spectral_radius: 0.9992182863100242
    damping_ratio: 1.0
    natural_frequency: 0.782019387444677
    stable: true
  - k_e: 2000.0
    offset: 0.45028
    payload: 1.0
    spectral_radius: 0.9992166209874959
    damping_ratio: 1.0
    natural_frequency: 0.7836860141856739
    stable: true
  - k_e: 200000.0
    offset: 0.45028
    payload: 0.0
    spectral_radius: 0.9991896675316745
    damping_ratio: 1.0
    natural_frequency: 0.810660965153211
    stable: true
  - k_e: 20000.0
    offset: 0.44028
    payload: 0.0
    spectral_radius: 0.9991905369200889
    damping_ratio: 1.0
    natural_frequency: 0.8097908720523745
    stable: true
  - k_e: 20000.0
    offset: 0.44028
    payload: 1.0
    spectral_radius: 0.999217119323988
    damping_ratio: 1.0
    natural_frequency: 0.7831872871254459
    stable: true
  ranges:
    k_e:
      unit: N/m
      training:
      - 2000.0
      - 200000.0
      status: stable
      stable_from: below the searched range (20 N/m)
      stable_to: 252486.10003578372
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
warnings:
- 'the loss is not smooth at the tuned gains: zeta_t: not smooth at any step tried
  (h = 1e-06 to 0.001): the differences +252, +180, +6.68, +7.24 do not settle; the
  gradient says +7.237'
