"""Shipped fusion weights: ``default.safetensors`` + ``default.json`` (for the stand-in body).

A package only so that the weights travel as package data; load them with
``fusion_model.load_fusion_model()``. Reproduce with the command in ``docs/fusion_model.md``.
"""
