"""`excavlog replay campaign` writes a Hive-partitioned Parquet dataset that DuckDB reads as
one table (the query the README shows) and pyarrow reads as a partitioned dataset.

Needs: pip install duckdb pyarrow pytest
"""

import pytest

from analysis_helpers import run, sim

duckdb = pytest.importorskip("duckdb")
ds = pytest.importorskip("pyarrow.dataset")


def test_duckdb_reads_the_campaign_as_one_table(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    for i, td in enumerate([0.28, 0.3, 0.32, 0.34]):
        sim(logs / f"t{i}.mcap", td_hat=0.3, plant_td=td, duration=6.0)
    out = tmp_path / "campaign"
    run("replay", "campaign", logs, "--controller", "smc@1,td_hat=0.4", "--out", out, "--quiet")
    con = duckdb.connect()
    rows = con.execute(
        f"""SELECT variant, label, count(DISTINCT run_id) AS runs,
                   median(sigma_rms_ratio) AS median_ratio
            FROM read_parquet('{out}/*/*.parquet', hive_partitioning = true)
            GROUP BY variant, label ORDER BY variant"""
    ).fetchall()
    assert [r[0] for r in rows] == ["baseline", "smc_1_td_hat_0.4-" + rows[1][0].split("-")[-1]]
    assert all(r[2] == 4 for r in rows), rows
    assert rows[0][3] == 1.0 and rows[1][1] == "smc@1,td_hat=0.4"
    table = ds.dataset(out, format="parquet", partitioning="hive").to_table()
    assert table.num_rows == 8
    assert set(table.column("variant").to_pylist()) == {r[0] for r in rows}
