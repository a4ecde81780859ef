"""Real robot arms: any fixed-base serial (or tree) arm from a URDF or MJCF file.

- ``chain``: the arm as numbers (joints, bodies, frames);
- ``urdf``, ``mjcf``: reading the files into a chain;
- ``dynamics``: RNEA, CRBA, ABA and frame kinematics as CasADi expressions;
- ``model``: ``RobotArm``, a chain as a robotmpc model (x = [q, dq], u = joint forces);
- ``catalogue``: the arms of example-robot-data by name;
- ``loading``: ``load_arm(spec)``.
"""

from robotmpc.models.arms.catalogue import ARMS
from robotmpc.models.arms.chain import BodyInertia, Chain, ChainJoint, Frame, Placement
from robotmpc.models.arms.loading import load_arm
from robotmpc.models.arms.model import RobotArm

__all__ = ["ARMS", "BodyInertia", "Chain", "ChainJoint", "Frame", "Placement", "RobotArm", "load_arm"]
