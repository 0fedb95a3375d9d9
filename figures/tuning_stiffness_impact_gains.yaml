controller: StiffnessGains
scenario: stiffness_slanted
task: stiffness_impact
gains:
  kp:
    value: 39.48069355080074
    unit: N/m
    meaning: stiffness K_p = kp I (the normal command is u_d = u_e + f_d/kp)
    tuned: true
  kv:
    value: 18.576743419236124
    unit: N s/m
    meaning: damping K_v = kv I
    tuned: true
  f_d_knot_0:
    value: -1.2101782187656815
    unit: N
    meaning: B-spline coefficient 0 added to the force reference
    tuned: true
  f_d_knot_1:
    value: -2.042881157574676
    unit: N
    meaning: B-spline coefficient 1 added to the force reference
    tuned: true
  f_d_knot_2:
    value: -2.101780639114547
    unit: N
    meaning: B-spline coefficient 2 added to the force reference
    tuned: true
  f_d_knot_3:
    value: -2.2064207859514857
    unit: N
    meaning: B-spline coefficient 3 added to the force reference
    tuned: true
  f_d_knot_4:
    value: -2.2006288019827065
    unit: N
    meaning: B-spline coefficient 4 added to the force reference
    tuned: true
  f_d_knot_5:
    value: -2.397248669927997
    unit: N
    meaning: B-spline coefficient 5 added to the force reference
    tuned: true
  f_d_knot_6:
    value: -1.9934786790563073
    unit: N
    meaning: B-spline coefficient 6 added to the force reference
    tuned: true
  f_d_knot_7:
    value: -2.8563420270115203
    unit: N
    meaning: B-spline coefficient 7 added to the force reference
    tuned: true
  f_d_knot_8:
    value: -3.2698303059105673
    unit: N
    meaning: B-spline coefficient 8 added to the force reference
    tuned: true
  f_d_knot_9:
    value: -2.382658859019361
    unit: N
    meaning: B-spline coefficient 9 added to the force reference
    tuned: true
  f_d_knot_10:
    value: -2.360630821841418
    unit: N
    meaning: B-spline coefficient 10 added to the force reference
    tuned: true
  f_d_knot_11:
    value: -0.9757183199347634
    unit: N
    meaning: B-spline coefficient 11 added to the force reference
    tuned: true
  f_d_knot_12:
    value: -1.3555843921152757
    unit: N
    meaning: B-spline coefficient 12 added to the force reference
    tuned: true
  f_d_knot_13:
    value: -1.6588467712260555
    unit: N
    meaning: B-spline coefficient 13 added to the force reference
    tuned: true
model:
  offset_model: 2.1213203435596424
  k_e_model: 1000.0
training_plants:
- offset: 2.1213203435596424
  k_e: 500.0
- offset: 2.1313203435596426
  k_e: 500.0
- offset: 2.1413203435596424
  k_e: 500.0
- offset: 2.1213203435596424
  k_e: 2000.0
- offset: 2.1313203435596426
  k_e: 2000.0
- offset: 2.1413203435596424
  k_e: 2000.0
loss:
  initial: 17.248135394790467
  final: 6.278996111308556
stability:
  margin: spectral_abscissa
  stable_below: 0.0
  units:
    spectral_abscissa: 1/s
    damping_ratio: '1'
    natural_frequency: rad/s
    offset: m
    k_e: N/m
  plants:
  - offset: 2.1213203435596424
    k_e: 500.0
    spectral_abscissa: -2.7221221642446953
    damping_ratio: 1.0
    natural_frequency: 2.7221221642446953
    stable: true
  - offset: 2.1313203435596426
    k_e: 500.0
    spectral_abscissa: -2.7221221642446953
    damping_ratio: 1.0
    natural_frequency: 2.7221221642446953
    stable: true
  - offset: 2.1413203435596424
    k_e: 500.0
    spectral_abscissa: -2.7221221642446953
    damping_ratio: 1.0
    natural_frequency: 2.7221221642446953
    stable: true
  - offset: 2.1213203435596424
    k_e: 2000.0
    spectral_abscissa: -2.7240985264832998
    damping_ratio: 1.0
    natural_frequency: 2.7240985264832998
    stable: true
  - offset: 2.1313203435596426
    k_e: 2000.0
    spectral_abscissa: -2.7240985264832998
    damping_ratio: 1.0
    natural_frequency: 2.7240985264832998
    stable: true
  - offset: 2.1413203435596424
    k_e: 2000.0
    spectral_abscissa: -2.7240985264832998
    damping_ratio: 1.0
    natural_frequency: 2.7240985264832998
    stable: true
  ranges:
    offset:
      unit: m
      training:
      - 2.1213203435596424
      - 2.1413203435596424
      status: stable
      stable_from: below the searched range (-0.02 m)
      stable_to: beyond the searched range (4.283 m)
      searched:
      - -0.020000000000000018
      - 4.282640687119285
      log: false
    k_e:
      unit: N/m
      training:
      - 500.0
      - 2000.0
      status: stable
      stable_from: below the searched range (5 N/m)
      stable_to: beyond the searched range (2e+05 N/m)
      searched:
      - 5.0
      - 200000.0
      log: true
warnings: []
