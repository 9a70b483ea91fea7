# MOTOMAN HP3, the robot of Li, Wu, Ma, Xu (2009), Table 1, in the session format's
# standard Denavit-Hartenberg convention (docs/session-format.md):
#   A_i = RotZ(theta_i) * TransZ(d_i) * TransX(a_i) * RotX(alpha_i),  theta_i = encoder_i - theta0_i
#   T_base<-flange = A_1 * ... * A_6
# Lengths in mm, angles in degrees. This is the same block a session.yaml carries under `robot:`.
model: MOTOMAN-HP3
dh:
  - {theta0_deg: 0,    alpha_deg: -90, a_mm: 100, d_mm: 0}
  - {theta0_deg: 90,   alpha_deg: 180, a_mm: 370, d_mm: 0}
  - {theta0_deg: 0,    alpha_deg: -90, a_mm: 85,  d_mm: 0}
  - {theta0_deg: 0,    alpha_deg: 90,  a_mm: 0,   d_mm: -380}
  - {theta0_deg: -180, alpha_deg: 90,  a_mm: 0,   d_mm: 0}
  - {theta0_deg: -180, alpha_deg: 180, a_mm: 0,   d_mm: -90}
