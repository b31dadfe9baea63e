"""fluorotrack: 3D bone kinematics from biplanar X-ray fluoroscopy.

Layers, lowest first: ``geometry`` (pure maths), ``imaging`` and ``models`` (image and
mesh processing), ``registration`` and ``tracking``, ``calibration``, ``evaluation`` and
``report``, ``simulate``, ``io`` (every file format) and ``cli`` (the command line).
"""

__version__ = "0.1.0"
