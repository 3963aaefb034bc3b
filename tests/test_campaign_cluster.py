"""A smoke campaign on a two-node local Ray cluster (ray.cluster_utils.Cluster),
joined by address as a user joins one started with ``ray start --head``: every
row comes back, from both nodes, with the same figures as a run done here."""

from __future__ import annotations

import pytest

from pybench.campaign.campaigns import load_campaign, read_runs, run_campaign, run_one


@pytest.fixture(scope="module")
def cluster(build_dir):
    pytest.importorskip("ray")
    import ray
    from ray.cluster_utils import Cluster

    small = 80 * 1024 * 1024
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "object_store_memory": small,
                                                            "include_dashboard": False})
    cluster.add_node(num_cpus=1, object_store_memory=small)
    cluster.wait_for_nodes()
    yield cluster
    ray.shutdown()
    cluster.shutdown()


def test_a_smoke_campaign_runs_on_a_two_node_cluster(cluster, repo_dir, tmp_path):
    campaign = load_campaign(repo_dir / "campaigns" / "smoke.toml")
    summary = run_campaign(campaign, tmp_path, address=cluster.address, progress=False)
    rows = read_runs(tmp_path).to_pylist()
    assert len(rows) == campaign.draws * len(campaign.laws) == sum(s["runs"] for s in summary["laws"].values())
    assert len({r["node"] for r in rows}) == 2, "both nodes ran runs"
    assert all(r["outcome"] != "error" for r in rows), [r["error"] for r in rows]
    here = run_one(campaign, 1, "smc-boundary")
    there = next(r for r in rows if (r["run_id"], r["law"]) == (1, "smc-boundary"))
    assert here["max_dynamic_error_mm"] == there["max_dynamic_error_mm"]
    assert here["chatter_hf_rms_v"] == there["chatter_hf_rms_v"]
