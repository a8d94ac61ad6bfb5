"""Shared helpers of the analysis interop tests: the release binary and its inputs.

Each test generates its own logs with the release binary (`excavlog sim`) and, for CAN
data, the `can_log` example of the analysis crate (a recorder-like log with the trial
machine's DBC attached). Set EXCAVLOG_BIN to use another binary.
"""

import os
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def excavlog_bin() -> Path:
    env = os.environ.get("EXCAVLOG_BIN")
    b = Path(env) if env else REPO / "target" / "release" / "excavlog"
    if not b.exists():
        subprocess.run(
            ["cargo", "build", "--release", "--quiet", "--bin", "excavlog"],
            cwd=REPO,
            check=True,
        )
    return b


def run(*args, check=True):
    """Runs the binary; returns the CompletedProcess (text)."""
    return subprocess.run(
        [str(excavlog_bin()), *map(str, args)],
        cwd=REPO,
        check=check,
        capture_output=True,
        text=True,
    )


def sim(out: Path, td_hat=0.3, plant_td=0.3, duration=4.0, pose="extended", setting="B"):
    run("sim", "--pose", pose, "--setting", setting, "--td-hat", td_hat,
        "--plant-td", plant_td, "--duration", duration, "--out", out)
    assert out.exists()
    return out


def example(package: str, name: str) -> list:
    """The command of a workspace example: the binary `cargo build --release --workspace
    --all-targets` already made (scripts/test.sh), else `cargo run` (which resolves the
    package's features alone and may rebuild much of the tree)."""
    built = REPO / "target" / "release" / "examples" / name
    if built.exists():
        return [str(built)]
    return ["cargo", "run", "--release", "--quiet", "-p", package, "--example", name, "--"]


def can_log(out: Path):
    subprocess.run(
        [*example("analysis", "can_log"), str(out)],
        cwd=REPO,
        check=True,
        capture_output=True,
    )
    assert out.exists()
    return out


def read_ticks(path: Path):
    """The /controller/tick messages of a log, decoded with the stock MCAP libraries."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    with open(path, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(m.log_time, p) for _, _, m, p in r.iter_decoded_messages(topics=["/controller/tick"])]
