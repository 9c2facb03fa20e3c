# Plant profile thesis_ch7 (schema tse-plant/1): as thesis_ch6, but T_m vs N from the three
# local first-order models of thesis Table 7.1 (eq. 7.5) blended by triangular memberships on N
# with peaks at the centres (eq. 7.3-7.4); flat outside the outer centres.  The 4 s discrete
# models are converted to continuous time exactly (ZOH inverse of a first-order model:
# pole -ln(-beta)/t_s, gain gamma/(1 + beta)) and then run at the plant step.  The g12 feed
# path and all of P_m are those of thesis_ch6.
# Note: the table's operating points and gains do not join up (209 + 0.135 x 20 != 209.5), so
# the blended static map T_m(N) is piecewise and flatter than each local gain between the
# centres, and a move away from the middle centre gives a small kick as the weights shift (as
# the thesis's n-PI saw at regime changes).  At the reset point, 140 rpm (h2 = h3 = 0.5), the
# blend gives T_m = 210.32 degC, not ch. 6's 211.
extends: thesis_ch6
name: thesis_ch7
description: >
  Multimodel plant of thesis ch. 7: T_m vs N blended from three local models (centres 110,
  130, 150 rpm; T_m 209, 209.5, 211 degC); feed path and P_m as thesis_ch6.
melt_temperature:
  kind: multimodel
  multimodel:                     # [thesis] Table 7.1
    sample_time_s: 4.0
    centres_rpm: [110.0, 130.0, 150.0]
    operating_points_c: [209.0, 209.5, 211.0]
    beta: [-0.9204, -0.9179, -0.9309]
    gamma: [0.01077, 0.01054, 0.00793]
