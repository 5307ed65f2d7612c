"""Load: several client processes, mixed requests, one node (bench/soak.py, smaller)."""
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, 'bench'))

import soak  # noqa: E402


def test_every_request_answered_once_and_by_its_own_plan(tmp_path):
    out = soak.soak(clients=3, requests=90, workdir=str(tmp_path))
    assert out['answered'] == 90 and not out['failures'], out['failures'][:5]
    # exactly one status record per plan (the connection warm-ups are plans too)
    assert out['logged_statuses'] == 90 + out['warmups']
    rss = [r for _, r in out['rss_mb']]
    assert max(rss) - rss[0] < 100.0, rss  # bounded memory
