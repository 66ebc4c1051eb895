"""legcap — lower-limb posture capture with five Xsens DOT sensors and a quaternion Kalman filter.

Data path (one module per step):

    sources/ (simulator, recordings, sensors) → formats/ (session folder, DOT CSV)
    → alignment → qkf (filter bank) → kinematics → statistics → evaluation / dashboard
"""

__version__ = "0.1.0"
