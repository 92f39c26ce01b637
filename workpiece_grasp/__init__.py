"""workpiece_grasp: find and pick the optimal suction grasp on planar sheet-metal workpieces."""
__version__ = '0.1.0'
