"""Foxglove: the live bridge (`bushwhack view`, `python -m stack.foxglove.bridge`), its protocol front,
parameter panel and scene markers, and the layout shipped in configs/foxglove/ (`python -m stack.foxglove.layout`)."""
