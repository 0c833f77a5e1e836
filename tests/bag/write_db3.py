#!/usr/bin/python3
"""Writes a rosbag2 SQLite bag (folder with metadata.yaml and one .db3) from the CDR messages
write_ros2.js --cdr-dump serialized (@foxglove/rosmsg2-serialization), with python's sqlite3
and rosbag2's schema (rosbag2_storage_default_plugins, Humble).

usage: write_db3.py MESSAGES.cdr OUT_DIR"""
import os
import struct
import sqlite3
import sys

SCHEMA = """
CREATE TABLE schema(schema_version INTEGER PRIMARY KEY, ros_distro TEXT NOT NULL);
CREATE TABLE metadata(id INTEGER PRIMARY KEY, metadata_version INTEGER NOT NULL, metadata TEXT NOT NULL);
CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL,
                    serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL);
CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, timestamp INTEGER NOT NULL, data BLOB NOT NULL);
CREATE INDEX timestamp_idx ON messages (timestamp ASC);
"""


def read_dump(path):
    data = open(path, "rb").read()
    pos = 0
    while pos < len(data):
        (n,) = struct.unpack_from("<I", data, pos); pos += 4
        topic = data[pos:pos + n].decode(); pos += n
        (n,) = struct.unpack_from("<I", data, pos); pos += 4
        type_ = data[pos:pos + n].decode(); pos += n
        (ns, size) = struct.unpack_from("<QI", data, pos); pos += 12
        yield topic, type_, ns, data[pos:pos + size]
        pos += size


def main():
    dump, out = sys.argv[1], sys.argv[2]
    os.makedirs(out, exist_ok=True)
    name = os.path.basename(os.path.normpath(out)) + "_0.db3"
    db = sqlite3.connect(os.path.join(out, name))
    db.executescript(SCHEMA)
    db.execute("INSERT INTO schema VALUES (3, 'humble')")
    topics, counts, first, last = {}, {}, None, None
    for topic, type_, ns, cdr in read_dump(dump):
        if topic not in topics:
            topics[topic] = len(topics) + 1
            db.execute("INSERT INTO topics VALUES (?, ?, ?, 'cdr', '')", (topics[topic], topic, type_))
            counts[topic] = (type_, 0)
        db.execute("INSERT INTO messages (topic_id, timestamp, data) VALUES (?, ?, ?)", (topics[topic], ns, cdr))
        counts[topic] = (type_, counts[topic][1] + 1)
        first = ns if first is None else min(first, ns)
        last = ns if last is None else max(last, ns)
    db.commit()
    db.close()
    lines = ["rosbag2_bagfile_information:", "  version: 5", "  storage_identifier: sqlite3",
             "  duration:", f"    nanoseconds: {last - first}", "  starting_time:", f"    nanoseconds_since_epoch: {first}",
             f"  message_count: {sum(c for _, c in counts.values())}", "  topics_with_message_count:"]
    for topic, (type_, count) in counts.items():
        lines += ["    - topic_metadata:", f"        name: {topic}", f"        type: {type_}",
                  "        serialization_format: cdr", "        offered_qos_profiles: \"\"", f"      message_count: {count}"]
    lines += ["  compression_format: \"\"", "  compression_mode: \"\"", "  relative_file_paths:", f"    - {name}"]
    open(os.path.join(out, "metadata.yaml"), "w").write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
