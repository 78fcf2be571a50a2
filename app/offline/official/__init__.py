"""Checkpoints written by the official ViTacFormer and ACT code, run as that code runs them.

``models`` rebuilds their module trees (state-dict keys and shapes equal the official ones),
``formats`` recognises the files, ``stats`` their normalisation, ``episodes`` their datasets,
``inference`` builds inputs and turns outputs back into absolute joint targets.
"""
