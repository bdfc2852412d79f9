"""Numerics of dustcollide: numba functions over structure-of-arrays grain state.

May import schemas/ (to read a Material or a Shape); never campaign/.
"""
KERNEL_VERSION = "1"
