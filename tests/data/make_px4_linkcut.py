"""Make tests/data/px4-linkcut/ from a real PX4 SIH flight with each vehicle's ULog
(the team's `px4-sih-ulog` set: a 4 + 1 capture flight, c2's link cut for 15 s).

The sample keeps 30 s of it around the cut (mission 15-45 s): the recording without its
Foxglove scene topics, and c1's and c2's ULogs with the topics `swarmcap report --ulog`
and `swarmcap fit` read, the fast ones thinned to 15 Hz (pyulog writes them back).

    .venv/bin/python tests/data/make_px4_linkcut.py ../shared/data/px4-sih-ulog
"""

import json
import sys
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from pyulog import ULog

from gcs.log.ulog import TOPICS

OUT = Path(__file__).parent / "px4-linkcut"
WINDOW = (15.0, 45.0)  # mission s
FAST = 15.0  # Hz: the most kept of a topic
KEEP = ("/mission", "/loop", "/events", "/mocap")


def trim_recording(src: Path, dst: Path) -> tuple[float, float]:
    """The recording's ticks in WINDOW, every event; returns the window in wall s."""
    with open(src, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        t0 = None
        for _, _ch, m in reader.iter_messages(topics=["/mission"]):
            t = json.loads(m.data)["t"]
            t0 = t0 if t0 is not None else (m.log_time * 1e-9 - t)
        lo, hi = t0 + WINDOW[0], t0 + WINDOW[1]
    with open(src, "rb") as f, open(dst, "wb") as g:
        reader = make_reader(f)
        w = Writer(g, compression=CompressionType.ZSTD)
        w.start(profile="swarmcap", library="make_px4_linkcut")
        for md in reader.iter_metadata():
            w.add_metadata(md.name, md.metadata)
        schemas, channels = {}, {}
        for sid, s in summary.schemas.items():
            schemas[sid] = w.register_schema(s.name, s.encoding, s.data)
        for cid, c in summary.channels.items():
            if c.topic.startswith(KEEP) or c.topic.endswith("/state"):
                channels[cid] = w.register_channel(c.topic, c.message_encoding,
                                                   schemas[c.schema_id], c.metadata)
        for _, ch, m in reader.iter_messages():
            if ch.id in channels and (ch.topic == "/events" or lo <= m.log_time * 1e-9 <= hi):
                w.add_message(channels[ch.id], m.log_time, m.data, m.publish_time)
        w.finish()
    return lo, hi


def trim_ulog(src: Path, dst: Path, boot_window: tuple[float, float]) -> None:
    u = ULog(str(src), TOPICS)
    lo, hi = (x * 1e6 for x in boot_window)
    for d in u.data_list:
        t = d.data["timestamp"].astype(np.float64)
        keep = (t >= lo) & (t <= hi)
        rate = 1e6 / np.median(np.diff(t)) if len(t) > 1 else 0.0
        if rate > FAST * 1.5:
            keep &= (np.arange(len(t)) % int(round(rate / FAST))) == 0
        for k in d.data:
            d.data[k] = d.data[k][keep]
    u._logged_messages = [m for m in u.logged_messages if lo <= m.timestamp <= hi]
    u.write_ulog(str(dst))


def main(shared: Path) -> None:
    OUT.mkdir(exist_ok=True)
    lo, hi = trim_recording(shared / "linkcut.mcap", OUT / "linkcut.mcap")
    for name in ("c1", "c2"):
        src = shared / f"linkcut-{name}.ulg"
        boot = ULog(str(src), ["vehicle_status"]).msg_info_dict["boot_time_utc_us"] * 1e-6
        # PX4's boot clock is within 0.02 s of the wall on SITL: 2 s of margin
        trim_ulog(src, OUT / f"linkcut-{name}.ulg", (lo - boot - 2.0, hi - boot + 2.0))


if __name__ == "__main__":
    main(Path(sys.argv[1]))
