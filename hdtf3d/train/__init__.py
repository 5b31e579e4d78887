"""Thin audio-driven 3D facial animation trainer on hdtf3d shards (paper §3.2-§4).

dataset.py (windows of T frames from shards + wav), model.py (audio encoder + transformer + style
modulation), geometry.py (face model, lip landmarks, projection), losses.py (regression, mouth closure),
metrics.py (LDE/LVE/EDE/EVE), trainer.py (train/evaluate, checkpoints), animate.py (audio -> shard),
emotion.py (templates). Configs live in config.py.
"""
