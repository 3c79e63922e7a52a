"""Constants shared by the PDM scorer: nuPlan Pacifica ego, the 11-dim state layout, the sampling grid."""

from __future__ import annotations

from enum import IntEnum

import numpy as np

# nuPlan get_pacifica_parameters(), metres.
EGO_WIDTH = 2.297
EGO_FRONT_LENGTH = 4.049  # rear axle -> front bumper
EGO_REAR_LENGTH = 1.127  # rear axle -> rear bumper
EGO_LENGTH = 5.176
WHEEL_BASE = 3.089
REAR_AXLE_TO_CENTER = EGO_LENGTH / 2 - EGO_REAR_LENGTH  # 1.461

DT = 0.1  # proposal sampling interval [s]
NUM_POSES = 40  # 41 states, 0..4 s
POSE_DT = 0.5  # agent output / log sampling [s]
HISTORY_S = 1.5  # human past used by history comfort (v2)
STOPPED_SPEED = 5e-2  # nuPlan is_track_stopped / stopped-ego threshold [m/s]


class StateIndex(IntEnum):
    """PDM 11-dim state, all at the rear axle."""

    X = 0
    Y = 1
    HEADING = 2
    VELOCITY_X = 3
    VELOCITY_Y = 4
    ACCELERATION_X = 5
    ACCELERATION_Y = 6
    STEERING_ANGLE = 7
    STEERING_RATE = 8
    ANGULAR_VELOCITY = 9
    ANGULAR_ACCELERATION = 10


STATE_DIM = len(StateIndex)

# AGENT_CLASSES index -> nuPlan AGENT_TYPES membership: vehicles, pedestrians and bicycles are agents
# (they keep their velocity; hitting one scores 0), cones and barriers are static objects (0.5).
STATIC_CLASSES = ("traffic_cone", "barrier")


def initial_state(velocity: np.ndarray, acceleration: np.ndarray) -> np.ndarray:
    """(11,) ego state at the origin of its own rear-axle frame, as navsim's ego_status_to_ego_state builds it from a
    NAVSIM ego status: rear-axle velocity and acceleration; tire steering angle and yaw rate 0 (not logged)."""
    s = np.zeros(STATE_DIM)
    s[StateIndex.VELOCITY_X : StateIndex.VELOCITY_Y + 1] = velocity
    s[StateIndex.ACCELERATION_X : StateIndex.ACCELERATION_Y + 1] = acceleration
    return s
