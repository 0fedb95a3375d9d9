controller: HybridGains
scenario: hybrid_slanted
task: hybrid_slanted_robust_margin
gains:
  kTp:
    value: 2042.382993954635
    unit: 1/s²
    meaning: tangent position loop, proportional
    tuned: true
  kTv:
    value: 89.35335517396251
    unit: 1/s
    meaning: tangent position loop, derivative
    tuned: true
  kNp:
    value: 11084.047029034758
    unit: 1/s²
    meaning: normal force loop, proportional
    tuned: true
  kNv:
    value: 135.1450784793934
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
  initial: 18.24922295697669
  final: 0.031308814105071046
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
    spectral_radius: 0.954812984999164
    damping_ratio: 0.9998734825870451
    natural_frequency: 46.2456357822675
    stable: true
  - k_e: 1000.0
    spectral_radius: 0.9548129849991638
    damping_ratio: 0.9998734825870169
    natural_frequency: 46.24563578226898
    stable: true
  - k_e: 2000.0
    spectral_radius: 0.9548129849991644
    damping_ratio: 0.9998734825869908
    natural_frequency: 46.24563578226944
    stable: true
  ranges:
    k_e:
      unit: N/m
      training:
      - 500.0
      - 2000.0
      status: stable
      stable_from: below the searched range (5 N/m)
      stable_to: 26112.84702668133
      searched:
      - 5.0
      - 200000.0
      log: true
warnings: []
