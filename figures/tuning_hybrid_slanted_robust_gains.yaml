controller: HybridGains
scenario: hybrid_slanted
task: hybrid_slanted_robust
gains:
  kTp:
    value: 1937.6778481858917
    unit: 1/s²
    meaning: tangent position loop, proportional
    tuned: true
  kTv:
    value: 62.33379033880458
    unit: 1/s
    meaning: tangent position loop, derivative
    tuned: true
  kNp:
    value: 370936.7802301762
    unit: 1/s²
    meaning: normal force loop, proportional
    tuned: true
  kNv:
    value: 395.19813874432396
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
  initial: 9.775200752876337
  final: 0.028304538210112203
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
    spectral_radius: 0.968831795816636
    damping_ratio: 0.7080320964035683
    natural_frequency: 44.72151424834341
    stable: true
  - k_e: 1000.0
    spectral_radius: 0.9688317958166359
    damping_ratio: 0.7080320964035673
    natural_frequency: 44.72151424834363
    stable: true
  - k_e: 2000.0
    spectral_radius: 0.9874417170110886
    damping_ratio: 0.014097935255077156
    natural_frequency: 896.4294748315288
    stable: true
  ranges:
    k_e:
      unit: N/m
      training:
      - 500.0
      - 2000.0
      status: stable
      stable_from: below the searched range (5 N/m)
      stable_to: 2134.843547189231
      searched:
      - 5.0
      - 200000.0
      log: true
warnings:
- the tuned controller loses stability at k_e = 2134.84, only 6.74 % beyond the largest
  training value 2000
