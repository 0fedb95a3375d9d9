controller: HybridGains
scenario: hybrid_slanted
task: hybrid_slanted_robust_margin
gains:
  kTp:
    value: 2042.3829905465416
    unit: 1/s²
    meaning: tangent position loop, proportional
    tuned: true
  kTv:
    value: 89.35335517249956
    unit: 1/s
    meaning: tangent position loop, derivative
    tuned: true
  kNp:
    value: 11084.047026171807
    unit: 1/s²
    meaning: normal force loop, proportional
    tuned: true
  kNv:
    value: 135.14507864025327
    unit: 1/s
    meaning: normal force loop, derivative
    tuned: true
model:
  k_e_model: 1000.0
training_plants:
- k_e: 500.0
- k_e: 1000.0
- k_e: 2000.0
loss:
  initial: 18.24922295697656
  final: 0.03130881410551518
stability:
  margin: spectral_radius
  stable_below: 1.0
  units:
    spectral_radius: '1'
    damping_ratio: '1'
    natural_frequency: rad/s
    k_e: N/m
  plants:
  - k_e: 500.0
    spectral_radius: 0.9548129849990382
    damping_ratio: 0.9998734834241799
    natural_frequency: 46.245635743680566
    stable: true
  - k_e: 1000.0
    spectral_radius: 0.9548129849990387
    damping_ratio: 0.9998734834242045
    natural_frequency: 46.245635743679
    stable: true
  - k_e: 2000.0
    spectral_radius: 0.9548129849990387
    damping_ratio: 0.9998734834241799
    natural_frequency: 46.2456357436801
    stable: true
  ranges:
    k_e:
      unit: N/m
      training:
      - 500.0
      - 2000.0
      status: stable
      stable_from: below the searched range (5 N/m)
      stable_to: 26112.847064935228
      searched:
      - 5.0
      - 200000.0
      log: true
warnings: []
