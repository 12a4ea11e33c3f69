"""Numerical analysis shared by every design and by the evaluator and the sweeps: the modal table
(:mod:`.modal`), frequency responses and margins (:mod:`.frequency`), exact sampled simulation
(:mod:`.simulate`), batched spectra (:mod:`.spectrum`), Riccati and Lyapunov solves with their
re-checks (:mod:`.riccati`) and the one implementation of every response metric (:mod:`.metrics`)."""
