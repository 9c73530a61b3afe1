"""`rlihf sweep`: a whole protocol (decoder, training runs, evaluations, report) as Ray tasks.

protocol.py reads and checks the TOML protocol (and the built-in presets), plan.py expands it
into a graph of stage calls with their artefact keys, cluster.py starts or joins Ray,
engine.py runs the pending nodes as Ray tasks, live.py shows their progress.
"""
