"""Training tools (not part of the runtime): the default wheel detector shipped in ``pipeline/models``.

Needs the ``train`` extra (PyTorch, onnx); the product itself needs only onnxruntime.
"""
