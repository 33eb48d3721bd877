"""Deployment: ONNX export of a checkpoint, a fixed-rate runtime with a safety layer, the simulator
as the robot (`dydex deploy sim`) and fault injection. See docs/deploy.md.

    dydex export --checkpoint checkpoints/mappo_rgb --out out/export/mappo_rgb
    dydex deploy sim --export out/export/mappo_rgb --objects train --episodes 20
"""
