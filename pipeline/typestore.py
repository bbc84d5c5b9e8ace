"""The rosbags type stores that serialise, deserialise and describe ROS messages, one per ROS release.

Building a store imports rosbags' generated type modules (tens of milliseconds), so each is made
once and shared: the cloud builder (``pipeline.pointcloud.message``), the packet decoders (which
register the packet types in the ``ros1`` and ``ros2`` stores), the TF reader and the ROS 2 bag
source's generated schemas all use the same ones. rosbags is imported only when a store is first
asked for.
"""

from __future__ import annotations

from functools import cache
from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

#: ``ros1``: ROS 1 Noetic (the ROS 1 bags and ``ros1`` MCAP channels); ``ros2``: ROS 2 Humble (CDR);
#: ``latest``: rosbags' newest ROS 2 release, for schema text of types Humble may not know
StoreName = Literal["ros1", "ros2", "latest"]

_STORES: dict[str, str] = {"ros1": "ROS1_NOETIC", "ros2": "ROS2_HUMBLE", "latest": "LATEST"}


def typestore(name: StoreName = "ros2") -> Typestore:
    """The shared rosbags type store ``name``."""
    return _store(_STORES[name])


@cache
def _store(member: str) -> Typestore:
    """rosbags' store ``Stores.<member>``, made once (cached by member, however ``typestore`` was called)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores[member])


def ros_typestore(ros1: bool) -> Typestore:
    """The store for a message encoding: ``ros1`` for ROS 1 serialisation, else ``ros2`` (CDR)."""
    return typestore("ros1" if ros1 else "ros2")


def ros2_msgdef(msgtype: str) -> str:
    """The ros2msg definition of ``msgtype`` with its dependencies, as an MCAP ``ros2msg`` schema holds
    it; '' for a type no store of ours knows.

    rosbags' newest release knows the standard messages; the packet types we decode
    (``velodyne_msgs``, ``ouster_ros`` ...) are known once ``pipeline.packets.messages`` has registered
    them, so that a bag which carries no definitions still gets schemas the ``mcap`` decoders read.
    """
    from pipeline.packets.messages import is_packet_schema
    from pipeline.packets.messages import typestore as packet_typestore

    store = packet_typestore(False) if is_packet_schema(msgtype) else typestore("latest")
    try:
        return str(store.generate_msgdef(msgtype, ros_version=2)[0])
    except Exception:  # noqa: BLE001 - rosbags raises several types for a type it does not know
        return ""
