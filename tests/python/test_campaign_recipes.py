"""The batch-engine recipes in docs/recipes/ (a Kubernetes Indexed Job, a Slurm job array, a
GitHub Actions matrix): their syntax, their shard arithmetic (N shards declared the same
way everywhere in a recipe), and the environment each engine gives its tasks, run for
real through `--shard auto` / `--shard K/N`: the shards partition the logs and merge into
what one process writes.

Needs: pip install pyyaml pytest
"""

import os
import re
import subprocess
from pathlib import Path

import pytest

from analysis_helpers import REPO, excavlog_bin, run, sim

yaml = pytest.importorskip("yaml")
RECIPES = REPO / "docs" / "recipes"


def k8s():
    job = yaml.safe_load((RECIPES / "k8s-indexed-job.yaml").read_text())
    spec = job["spec"]
    assert job["kind"] == "Job" and spec["completionMode"] == "Indexed"
    c = spec["template"]["spec"]["containers"][0]
    env = {e["name"]: e["value"] for e in c["env"]}
    assert spec["completions"] == spec["parallelism"] == int(env["JOB_COMPLETIONS"])
    assert "--shard auto" in " ".join(c["command"])
    return spec["completions"]


def slurm():
    path = RECIPES / "slurm-campaign.sh"
    subprocess.run(["bash", "-n", str(path)], check=True)
    text = path.read_text()
    lo, hi = map(int, re.search(r"#SBATCH --array=(\d+)-(\d+)", text).groups())
    assert lo == 0 and "--shard auto" in text
    return hi - lo + 1


def github():
    wf = yaml.safe_load((RECIPES / "github-campaign.yml").read_text())
    job = wf["jobs"]["campaign"]
    shards = job["strategy"]["matrix"]["shard"]
    n = len(shards)
    assert shards == list(range(1, n + 1))
    cmd = " ".join(s.get("run", "") for s in job["steps"])
    assert f"--shard ${{{{ matrix.shard }}}}/{n}" in cmd, cmd
    assert "merge" in " ".join(s.get("run", "") for s in wf["jobs"]["merge"]["steps"])
    return n


def tree(d: Path):
    return {p.relative_to(d): p.read_bytes() for p in d.rglob("*.parquet")}


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("logs")
    for i in range(9):
        sim(d / f"trial-{i}.mcap", td_hat=0.3, plant_td=0.28 + 0.01 * i, duration=4.0)
    return d


@pytest.mark.parametrize("engine", ["kubernetes", "slurm", "github"])
def test_each_engine_partitions_the_logs(engine, logs, tmp_path):
    n = {"kubernetes": k8s, "slurm": slurm, "github": github}[engine]()
    whole = tmp_path / "whole"
    run("replay", "campaign", logs, "--controller", "smc@1,td_hat=0.4", "--out", whole, "--quiet")
    shards = []
    for i in range(n):
        env = {k: v for k, v in os.environ.items()
               if not k.startswith(("JOB_", "SLURM_", "EXCAVLOG_SHARD"))}
        shard = ["--shard", "auto"]
        if engine == "kubernetes":
            env.update(JOB_COMPLETION_INDEX=str(i), JOB_COMPLETIONS=str(n))
        elif engine == "slurm":
            env.update(SLURM_ARRAY_TASK_ID=str(i), SLURM_ARRAY_TASK_MIN="0",
                       SLURM_ARRAY_TASK_COUNT=str(n))
        else:
            shard = ["--shard", f"{i + 1}/{n}"]
        out = tmp_path / f"shard-{i}"
        subprocess.run([str(excavlog_bin()), "replay", "campaign", str(logs), "--controller",
                        "smc@1,td_hat=0.4", *shard, "--out", str(out), "--quiet"],
                       check=True, env=env, capture_output=True)
        shards.append(out)
    merged = tmp_path / "merged"
    run("merge", *shards, "--out", merged)
    assert tree(merged) == tree(whole)
    runs = [set(p.name for p in s.rglob("variant=baseline/*.parquet")) if s.exists() else set()
            for s in shards]
    assert sum(len(r) for r in runs) == 9 and len(set().union(*runs)) == 9
