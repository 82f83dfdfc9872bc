"""Body models: quadrotor, double integrator, point-mass load."""

from jaxadmm.models.base import CABLE_MODELS, Body
from jaxadmm.models.point_mass import (
    PointMass,
    PointMassParams,
    default_gravity,
    double_integrator,
    load,
    point_mass_params,
)
from jaxadmm.models.quadrotor import Quadrotor, QuadrotorParams, quadrotor_params

__all__ = [
    "CABLE_MODELS",
    "Body",
    "PointMass",
    "PointMassParams",
    "Quadrotor",
    "QuadrotorParams",
    "default_gravity",
    "double_integrator",
    "load",
    "point_mass_params",
    "quadrotor_params",
]
