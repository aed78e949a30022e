"""Training loops for the prior's networks (``groomfit train ...``).

:mod:`prior.train.loop` holds what every network's training shares
(checkpoints, resume, logs, learning-rate schedule, torchrun/DDP);
one module per network builds its data and loss on top.
"""
