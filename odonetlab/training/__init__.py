"""Training OdoNet (torch, the ``train`` extra): network, training loop, ONNX export with its card,
the shared pipeline of the training and evaluation tools, and the studied post-filters."""
