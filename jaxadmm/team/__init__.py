"""The team layer: b agents and one load coupled by cables.

model (Team, TeamData, coupling rows, joint simulation, team cost), environment (local
constraints), trim (hover equilibria), copies (position copies of the tension model), duals
(the constraint layout and its multiplier updates), subproblems (the agent and load iLQR
problems of ADMM), presolve (first trajectories), admm (the outer loop), joint (the
centralised AL-iLQR), rounds (the RA-L 2020 variant).
"""
