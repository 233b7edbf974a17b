"""kubi_train: the PyTorch side of kubi's learned parts.

Trains the paper's three networks (neck chunk, two-stage gaze, ACT on foveated crops; Nakagawa
et al., §III-C), exports them to ONNX with a ``manifest.json`` (the model contract, see
``docs/models.md``), and writes small random-weight test models for the Rust crate
``kubi-models``. Modules:

- ``contract``: constants and the state layout shared with Rust (image sizes, chunk lengths).
- ``geometry``: Eq. 1–2 and the crop rectangles, pure functions (mirrored in Rust).
- ``nets``: the networks and their backbones (full-size and small).
- ``data``: the ``Dataset`` protocol, training samples and targets, a synthetic set.
- ``recording``: kubi's MCAP recordings (one file per episode) as a ``Dataset``.
- ``train``: the training CLI; ``export``: ONNX export and verification.
- ``pipeline``: the inference pipeline on onnxruntime (reference for Rust parity and benches).
- ``make_test_models``: deterministic small models + reference outputs for Rust tests.

Nothing here downloads at run time: backbones start from random weights unless a weights file
is given.
"""
