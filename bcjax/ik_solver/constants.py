"""Constants shared by the IK solver (bcjax.ik_solver.solve) and its fused kernel (bcjax.ik_solver.fused)."""

#: Longest task error a step acts on [m]: any two points within an arm's reach are closer
#: than this, so only targets far out of reach are affected (they step as toward one 4 m away in
#: their direction; without the cap, lam2 = |e|^2 overflows float32 beyond ~1e9 m and q is nan).
E_MAX = 4.0

#: A joint within this of a limit [rad] counts as at it (bcjax.ik_solver.solve._blocked).
LIMIT_EPS = 1e-6
