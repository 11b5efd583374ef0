# One RPDO1 of node 1 with a wrong data length at t = 1 s: the drive discards it and reports
# EMCY 0x8210 (PDO length); the controller stops on the EMCY and recovers.
name: faults/wrong-length
timing: {duration_s: 3}
controller: {recovery: true}
faults:
  - {kind: wrong_length, frames: [RPDO1], nodes: [1], t_start_s: 1.0, count: 1}
