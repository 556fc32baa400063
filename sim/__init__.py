"""sim: the PyBullet contact simulation of the gantry, the compliant BioTac mount and the scenes.

A peer of `rig`: neither imports the other, nor hapctl. pybullet is imported where it is used.
"""
