"""``canarm analyze``: the CANopen timing and latency report of any CAN capture.

Rooms, each one thing: `reader` (capture files -> chunks of frames as numpy arrays),
`mapping` (which COB-ID is which PDO of which node, and its layout), `sdo` (SDO transfers
followed and decoded), `texts` (CiA 301/402 words for EMCY codes and NMT states),
`stats` (streaming percentiles), `engine` (the per-bus and per-node analysis over the
stream), `report` (report.json and the printed summary), `plots` (the PNGs), `mcapfile`
(run.mcap for Foxglove and PlotJuggler) and `command` (the CLI entry).
"""
