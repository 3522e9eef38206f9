"""The trained navigators (RWKV-7 StateLinFormer, the SPOC-style Transformer, the GRU control), their
shared encoders, and the checkpoint format with the one agent wrapper (``policy``)."""
