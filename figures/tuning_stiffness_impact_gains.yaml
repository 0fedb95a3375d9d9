controller: StiffnessGains
scenario: stiffness_slanted
task: stiffness_impact
gains:
  kp:
    value: 35.11068867162953
    unit: N/m
    meaning: stiffness K_p = kp I (the normal command is u_d = u_e + f_d/kp)
    tuned: true
  kv:
    value: 16.749509238461574
    unit: N s/m
    meaning: damping K_v = kv I
    tuned: true
  f_d_knot_0:
    value: -1.4304556772403
    unit: N
    meaning: B-spline coefficient 0 added to the force reference
    tuned: true
  f_d_knot_1:
    value: -2.2720310400316373
    unit: N
    meaning: B-spline coefficient 1 added to the force reference
    tuned: true
  f_d_knot_2:
    value: -2.1856469540871206
    unit: N
    meaning: B-spline coefficient 2 added to the force reference
    tuned: true
  f_d_knot_3:
    value: -2.108054074776404
    unit: N
    meaning: B-spline coefficient 3 added to the force reference
    tuned: true
  f_d_knot_4:
    value: -1.9660533431640108
    unit: N
    meaning: B-spline coefficient 4 added to the force reference
    tuned: true
  f_d_knot_5:
    value: -2.3678595586693985
    unit: N
    meaning: B-spline coefficient 5 added to the force reference
    tuned: true
  f_d_knot_6:
    value: -2.218603238727212
    unit: N
    meaning: B-spline coefficient 6 added to the force reference
    tuned: true
  f_d_knot_7:
    value: -2.3828666929822884
    unit: N
    meaning: B-spline coefficient 7 added to the force reference
    tuned: true
  f_d_knot_8:
    value: -3.6228526375409844
    unit: N
    meaning: B-spline coefficient 8 added to the force reference
    tuned: true
  f_d_knot_9:
    value: -2.7520214078772613
    unit: N
    meaning: B-spline coefficient 9 added to the force reference
    tuned: true
  f_d_knot_10:
    value: -2.192428387534707
    unit: N
    meaning: B-spline coefficient 10 added to the force reference
    tuned: true
  f_d_knot_11:
    value: -1.8544779945855994
    unit: N
    meaning: B-spline coefficient 11 added to the force reference
    tuned: true
  f_d_knot_12:
    value: -0.7785689524408166
    unit: N
    meaning: B-spline coefficient 12 added to the force reference
    tuned: true
  f_d_knot_13:
    value: -2.241698611521403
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
  initial: 17.248135394795273
  final: 6.197407753307381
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
    spectral_abscissa: -2.7930187896847136
    damping_ratio: 1.0
    natural_frequency: 2.7930187896847136
    stable: true
  - offset: 2.1313203435596426
    k_e: 500.0
    spectral_abscissa: -2.7930187896847136
    damping_ratio: 1.0
    natural_frequency: 2.7930187896847136
    stable: true
  - offset: 2.1413203435596424
    k_e: 500.0
    spectral_abscissa: -2.7930187896847136
    damping_ratio: 1.0
    natural_frequency: 2.7930187896847136
    stable: true
  - offset: 2.1213203435596424
    k_e: 2000.0
    spectral_abscissa: -2.7957426769910545
    damping_ratio: 1.0
    natural_frequency: 2.7957426769910545
    stable: true
  - offset: 2.1313203435596426
    k_e: 2000.0
    spectral_abscissa: -2.7957426769910545
    damping_ratio: 1.0
    natural_frequency: 2.7957426769910545
    stable: true
  - offset: 2.1413203435596424
    k_e: 2000.0
    spectral_abscissa: -2.7957426769910545
    damping_ratio: 1.0
    natural_frequency: 2.7957426769910545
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
warnings:
- 'the loss is not smooth at the tuned gains: kp: not smooth at any step tried (h
  = 1e-06 to 0.001): the differences -0.284, -0.441, -0.468, -0.485 do not settle;
  the gradient says -0.4851; kv: not smooth at any step tried (h = 1e-06 to 0.001):
  the differences +0.121, +0.472, +0.66, +0.685 do not settle; the gradient says +0.6849;
  f_d_knot_6: not smooth at any step tried (h = 1e-06 to 0.001): the differences +0.00208,
  +5.16e-05, +5e-05, +4.71e-05 do not settle; the gradient says +4.97e-05'
