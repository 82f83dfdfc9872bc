"""The optimal-control core: one trajectory at a time.

status (outcome codes), loop (the one driver of every iterative solver), ilqr (unconstrained
least-squares iLQR), auglag (augmented-Lagrangian iLQR), constraints (PHR terms), costs
(quadratic tracking costs), integrators (explicit one-step schemes), quaternion (unit
quaternion algebra). Nothing here knows about teams, configs or files.
"""
