# Node 2 resets itself at t = 1 s (a watchdog reset, a brown-out): its joint loses torque, it
# sends a boot-up and is pre-operational with its power-on dictionary. The master quick-stops
# every drive, commissions node 2 again, NMT-starts it, re-enables every drive and finishes the
# run. Without controller.recovery the run stops, naming the reboot.
name: faults/drive-reset
drive: {watchdogs: enforce}  # the faults these scenarios show, in real time too
timing: {duration_s: 3}
controller: {recovery: true}
faults:
  - {kind: reset, from: drive, nodes: [2], t_start_s: 1.0}
