#!/usr/bin/env python3
"""Reads a polecam recording with Foxglove's own Python reader (the `mcap` package), as an
operator's tools would, independently of the Rust writer that made it.

  --finished   the file was closed in order (SIGTERM): it must have its summary, and reading
               it to its end must give exactly the summary's message count;
  --cut-at T   the writer was killed at Unix time T (SIGKILL): the file has no summary; the
               stream reader must read its complete chunks and stop cleanly at the cut, with
               the last message recorded no more than --within-s before T.

Prints one JSON line: messages per topic, the last log time, and what ended the read.
"""
import argparse
import json
import sys

from mcap.reader import NonSeekingReader, make_reader


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mcap", required=True)
    ap.add_argument("--finished", action="store_true")
    ap.add_argument("--cut-at", type=float)
    ap.add_argument("--within-s", type=float, default=5.0)
    a = ap.parse_args()
    topics: dict[str, int] = {}
    last_log_ns = 0
    ended = "end of file"
    with open(a.mcap, "rb") as f:
        if a.finished:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                print(f"{a.mcap}: no summary: the file was not finished", file=sys.stderr)
                return 1
            for _schema, channel, message in reader.iter_messages():
                topics[channel.topic] = topics.get(channel.topic, 0) + 1
                last_log_ns = max(last_log_ns, message.log_time)
            n = sum(topics.values())
            if n != summary.statistics.message_count:
                print(f"read {n} messages, the summary says {summary.statistics.message_count}", file=sys.stderr)
                return 1
        else:
            reader = NonSeekingReader(f, validate_crcs=True)
            try:
                # In file order: ordering by log time would read the whole file before the
                # first message and so lose everything at the cut.
                for _schema, channel, message in reader.iter_messages(log_time_order=False):
                    topics[channel.topic] = topics.get(channel.topic, 0) + 1
                    last_log_ns = max(last_log_ns, message.log_time)
            except Exception as e:  # the record cut by the kill; what came before stands
                ended = f"{type(e).__name__}: {e}"
    out = {"topics": topics, "last_log_s": last_log_ns / 1e9, "ended": ended}
    print(json.dumps(out))
    if not topics.get("/cpm"):
        print("no CPM in the recording", file=sys.stderr)
        return 1
    if a.cut_at is not None:
        lag = a.cut_at - last_log_ns / 1e9
        if not 0.0 <= lag <= a.within_s:
            print(f"the last message read was logged {lag:.2f} s before the kill (allowed {a.within_s})", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
