"""plant_sim: the truth the controller does not know exactly, speaking the rtctl CAN protocol.

Layers (each usable alone):

- `plant_sim.params.truth_parameters(cfg)` — the one place where the truth's parameters are
  made from a Config (Table 1 × plant_sim.mismatch, drifts, disturbance, resolution).
- `plant_sim.plant.TruthPlant` — frozen structure; pure
  `step(state, command, t_ns, fault_mask) -> (state, PeriodSamples)` over one control period,
  resolved at plant_sim.substeps nodes (amplifier hold/limit/bandwidth/watchdog, electronics
  delay, swept HEM, quadratic coupling, lifted exact-FOH rod).
- `plant_sim.node.Emulator` — the CAN node (amplifier + sensor + faults) over a python-can
  bus: `publish(t_ns)`, `consume(t_ns)`, `advance(t_ns, period_ns)`; lockstep under a
  simulated clock, or driven by `plant_sim.server.serve` in real time.
- `plant_sim.truthlog.TruthLog` — `/truth` MCAP at every substep (protobuf schema from the
  numpy dtype), written in the plant's process (lockstep, open-loop).
- `plant_sim.truth_writer.TruthWriter` — the same log for `plant-sim serve`: the loop pushes
  each period into a shared-memory ring and a writer process encodes and writes it.
- `plant_sim.openloop` — play a schedule open loop and measure the truth tracking error.
- `plant_sim.cli` — `plant-sim serve` and `plant-sim open-loop`.
"""
