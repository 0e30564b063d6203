"""``smdob export RUN_DIR --ros2-bag OUT``: a run's ``recording.mcap`` as a rosbag2 directory.

The bag (MCAP storage, CDR serialisation, ``metadata.yaml``) is written by rosbags, with the
topics and types of the live bridge (:mod:`transport.ros2`): every message of the recording
becomes one ``std_msgs/msg/Float64MultiArray`` on its ROS 2 topic, stamped with its tick's
time on the wall clock of the run's start: the recording's publish time (the tick's time)
plus the log time less the publish time of its first message (the sender's wall clock at
the start for ``smdob run``; zero for ``smdob sim --mcap``, in virtual time).  So ``ros2 bag
play`` replays the run at its rate and in tick order (the log times of two batches of
telemetry can interleave a tick or two), and ``ros2 bag info`` shows the run's date.
``recording.mcap`` itself keeps its JSON channels.
"""

from __future__ import annotations

import pathlib

from transport import ros2

from .mcap_io import read_mcap


class ExportError(ValueError):
    """A run folder or an output that cannot be exported (one line for the command line)."""


def run_of(topic: str) -> str:
    """The run id of a recording's topic ``smdob/<run>/...``."""
    return topic.split("/")[1]


def export_bag(run_dir, out) -> dict[str, int]:
    """Write the bag ``out`` from ``run_dir/recording.mcap``; returns the messages per ROS 2 topic."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    run_dir, out = pathlib.Path(run_dir), pathlib.Path(out)
    src = run_dir / "recording.mcap" if run_dir.is_dir() else run_dir
    if not src.is_file():
        raise ExportError(f"{run_dir}: no recording.mcap there")
    if out.exists():
        raise ExportError(f"--ros2-bag {out}: exists already (a bag is written into a new directory)")
    enc = ros2.Encoder()
    counts: dict[str, int] = {}
    conns = {}
    writer = Writer(out, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    try:
        offset = None
        for key, kind, agent, fields, log_ns, publish_ns in read_mcap(src, times=True):
            if kind not in ros2.FIELDS:
                continue
            if offset is None:
                offset = log_ns - publish_ns
            name = ros2.topic(run_of(key), kind, agent)
            conn = conns.get(name)
            if conn is None:
                conn = conns[name] = writer.add_connection(name, ros2.TYPE, typestore=enc.store)
                counts[name] = 0
            payload = enc.serialize(ros2.layout_of(kind, fields), ros2.values_of(kind, fields))
            writer.write(conn, int(publish_ns + offset), payload)
            counts[name] += 1
    finally:
        writer.close()
    return counts


def read_bag(path):
    """Yield ``(topic, timestamp ns, layout, data)`` of every message of a bag, decoded by rosbags."""
    from rosbags.rosbag2 import Reader

    enc = ros2.Encoder()
    with Reader(path) as reader:
        for conn, stamp, raw in reader.messages():
            layout, data = enc.decode(raw)
            yield conn.topic, stamp, layout, data
