#!/usr/bin/env python3
"""TensorBoard event-file fixture for `crates/ceer-learn/tests/tensorboard.rs`, and a reader check.

Writes `crates/ceer-learn/tests/fixtures/tfevents_reference.bin` with tensorboardX's own protobuf
classes and record writer (the format TensorBoard reads): the `brain.Event:2` file-version event,
then one scalar event per (step, tag) with fixed wall times. The Rust test encodes the same events
and must produce these bytes exactly.

    venv-torch/bin/pip install tensorboardX tensorboard
    venv-torch/bin/python scripts/gen_tfevents_fixture.py            # writes the fixture
    venv-torch/bin/python scripts/gen_tfevents_fixture.py --check RUN_DIR
        # loads every event file in RUN_DIR (e.g. one written by `ceer train pendulum`) with
        # TensorBoard's EventAccumulator and prints the scalar tags and their last values
"""
import argparse
import pathlib

SCALARS = [  # (step, tag, value, wall_time)
    (1, "train/mean_return", -1234.5, 1_700_000_001.5),
    (1, "loss/value", 0.125, 1_700_000_001.5),
    (2, "train/mean_return", -987.25, 1_700_000_003.0),
    (2, "loss/value", 3.0e-7, 1_700_000_003.0),
    (300, "policy/learning_rate", 1.0e-3, 1_700_001_000.0),
]
START_WALL_TIME = 1_700_000_000.0


def write_fixture(path: pathlib.Path) -> None:
    from tensorboardX.proto import event_pb2, summary_pb2
    from tensorboardX.record_writer import RecordWriter

    path.parent.mkdir(parents=True, exist_ok=True)
    w = RecordWriter(str(path))
    w.write(event_pb2.Event(wall_time=START_WALL_TIME, file_version="brain.Event:2").SerializeToString())
    for step, tag, value, wall in SCALARS:
        value_pb = summary_pb2.Summary.Value(tag=tag, simple_value=value)
        ev = event_pb2.Event(wall_time=wall, step=step, summary=summary_pb2.Summary(value=[value_pb]))
        w.write(ev.SerializeToString())
    w.flush()
    w.close()
    print(f"wrote {path} ({path.stat().st_size} bytes)")


def check(run_dir: pathlib.Path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir))
    acc.Reload()
    tags = acc.Tags()["scalars"]
    print(f"{run_dir}: {len(tags)} scalar tags")
    for tag in tags:
        events = acc.Scalars(tag)
        last = events[-1]
        print(f"  {tag}: {len(events)} points, last step {last.step} value {last.value:.6g}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=pathlib.Path,
                   default=pathlib.Path(__file__).resolve().parent.parent
                   / "crates/ceer-learn/tests/fixtures/tfevents_reference.bin")
    p.add_argument("--check", type=pathlib.Path, help="read a run folder with TensorBoard instead")
    a = p.parse_args()
    if a.check:
        check(a.check)
    else:
        write_fixture(a.out)


if __name__ == "__main__":
    main()
