"""The RC-car tasks: a differential-drive car with mismatched PWM motors and an 8-photosensor bar.

`model` holds the car itself (pure numpy, also run behind the UDP link); `track` the floors it drives on.
"""

from stochact.envs.car.model import NUM_SENSORS, Car, CarParams, Floor, MotorParams
from stochact.envs.car.track import Arc, Line, PlainFloor, default_course

__all__ = ["NUM_SENSORS", "Arc", "Car", "CarParams", "Floor", "Line", "MotorParams", "PlainFloor", "default_course"]
