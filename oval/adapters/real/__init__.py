"""The real adapters: YOLOE and SAM on ONNX Runtime, DAM, Qwen3 and Qwen3-VL over OpenAI-compatible servers.

They are built from their config slices by `oval.adapters.registry`.
"""
