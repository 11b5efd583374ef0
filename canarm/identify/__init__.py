"""``canarm identify``: the arm's parameters from a capture, and ``canarm excite``: a
trajectory that identifies them.

Rooms, each one thing: `samples` (a capture as joint samples per SYNC cycle, through
`canarm.analyze`'s reader and mapping), `filters` (zero-phase low-pass, differencing,
decimation), `model` (the regressor: the adapted parameters or the whole arm's base
parameters), `fit` (weighted least squares and its statistics), `engine` (the whole
identification), `report` (identify.json, the plot, the summary), `scenario_out`
(``--write-scenario``), `excite` (the Fourier excitation) and `command` (the CLI entries).
"""
