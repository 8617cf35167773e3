"""The estimation algorithm without Lightning: the loop, losses, shape inference, initial estimates
and synthetic shapes."""
