"""Plumbing shared by every part of bcjax: command lines, atomic writes, statistics, devices, XLA flags, errors."""
