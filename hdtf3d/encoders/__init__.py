"""EMOCA-v2 encoders: torch definitions (export only), ONNX export, demo weights and the ONNX runtime."""
