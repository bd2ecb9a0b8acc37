"""One analysis of a scenario and many: the engine's entry point (``engine.run_analysis``), its options and
result, the exact plant every reported number is re-simulated on, the metrics (TTS, delay, controllable
congestion; planners' VHT, VMT, TTI, PHED), the no-control and other candidate plans, sweeps in a process
pool, and a calibration ensemble's range."""
