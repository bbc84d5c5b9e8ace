"""The LiDAR simulator behind ``harpnext synth``: a procedural street, ray-cast by a spinning multi-beam
sensor.

``Drive(seed, scans, sensor)`` builds the world and yields labelled revolutions (``SimScan``);
``write_drive_mcap`` records them as a ROS 2 MCAP log. Modules: ``sensor`` (beam models), ``scene`` and
``primitives`` (geometry), ``objects`` (vehicles, people, furniture, plants, buildings), ``world`` (what
stands where: ``layout``, ``markings``, ``roadside``, ``clusters``, ``traffic``), ``ground``, ``raycast``,
``drive`` (ego motion, noise, intensity), ``rosmsgs`` and ``mcap_log`` (the log).
"""

from pipeline.synth.drive import Drive, SimScan
from pipeline.synth.mcap_log import GT_TOPIC, LIDAR_TOPIC, write_drive_mcap
from pipeline.synth.sensor import SENSORS, SensorModel, get_sensor

__all__ = [
    "GT_TOPIC",
    "LIDAR_TOPIC",
    "SENSORS",
    "Drive",
    "SensorModel",
    "SimScan",
    "get_sensor",
    "write_drive_mcap",
]
