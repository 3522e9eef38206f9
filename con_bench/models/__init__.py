"""The trained navigators (RWKV-7 StateLinFormer, the SPOC-style Transformer, the GRU control), their
shared encoders, and the checkpoint format with the one agent wrapper (``policy``)."""

# The model families a checkpoint's ``kind`` may name; here, apart from torch, so the command line can
# offer them without loading it.
MODEL_KINDS = ("statelinformer", "spoc", "gru")
