"""`oval models export`: the official checkpoints to the ONNX files and the models-config fragment OVAL reads.

Needs the `export` extra (ultralytics, segment-anything, onnx); labeling never imports this package.
"""
