controller: HybridGains
scenario: revolute_hybrid_wall
task: revolute_hybrid_wall_robust
gains:
  kTp:
    value: 932.7676981305511
    unit: 1/s²
    meaning: tangent position loop, proportional
    tuned: true
  kTv:
    value: 35.52673824447767
    unit: 1/s
    meaning: tangent position loop, derivative
    tuned: true
  kNp:
    value: 1999.9999999999998
    unit: 1/s²
    meaning: normal force loop, proportional
    tuned: true
  kNv:
    value: 499.99999999999983
    unit: 1/s
    meaning: normal force loop, derivative
    tuned: true
model:
  m2_model: 1.0
training_plants:
- m2: 0.7
- m2: 1.0
- m2: 1.4
loss:
  initial: 65699.66006061896
  final: 5.931697683824433
stability:
  margin: spectral_radius
  stable_below: 1.0
  units:
    spectral_radius: '1'
    damping_ratio: '1'
    natural_frequency: rad/s
    m2: kg
  plants:
  - m2: 0.7
    spectral_radius: 0.9959865595574969
    damping_ratio: 1.0
    natural_frequency: 4.0215159087731305
    stable: true
  - m2: 1.0
    spectral_radius: 0.995978720066056
    damping_ratio: 1.0
    natural_frequency: 4.029387021308203
    stable: true
  - m2: 1.4
    spectral_radius: 0.9959681025179546
    damping_ratio: 1.0
    natural_frequency: 4.040047494751681
    stable: true
  ranges:
    m2:
      unit: kg
      training:
      - 0.7
      - 1.4
      status: stable
      stable_from: 0.19462904491063415
      stable_to: 102.30493806497587
      searched:
      - 0.006999999999999999
      - 140.0
      log: true
warnings: []
