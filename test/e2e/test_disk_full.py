"""``mre run`` on a 3 MB tmpfs: the recorder fills it, says so once, closes its bag
(which opens without repair); the loop goes on to the end; the run prints the metrics
it can and exits 1 with one line."""
from __future__ import annotations

import os
from pathlib import Path
import subprocess

import pytest

from mre_control.bag.repair import needs_repair

pytestmark = pytest.mark.ros


@pytest.fixture
def tmpfs_3m(tmp_path):
    where = tmp_path / 'small'
    where.mkdir()
    done = subprocess.run(['mount', '-t', 'tmpfs', '-o', 'size=3m', 'tmpfs', str(where)],
                          capture_output=True) if os.geteuid() == 0 else None
    if done is None or done.returncode != 0:
        pytest.skip('mounting a tmpfs needs root (CAP_SYS_ADMIN)')
    yield where
    subprocess.run(['umount', '-l', str(where)], check=True)


def test_a_run_on_a_full_disk_keeps_controlling_and_says_so_once(run_mre, tmpfs_3m):
    out = tmpfs_3m / 'run'
    done = run_mre('run', '--duration', '10', '--out', str(out), '--quiet', timeout=180)
    assert done.returncode == 1, done.stdout + done.stderr
    assert 'Traceback' not in done.stderr, done.stderr
    lines = done.stderr.strip().splitlines()
    full = [ln for ln in lines if 'disk full at' in ln]
    # said when it happened, and once as the run's last line
    assert len(full) == 2 and lines[-1] == full[1], done.stderr
    assert lines[-1].startswith(f'mre run: bag_recorder: disk full at {out / "bag"}')
    assert 'the bag holds everything up to t=' in lines[-1]
    assert 'rms_acc_s' in done.stdout                      # the metrics it could
    bag = out / 'bag'
    assert not needs_repair(bag)
    log = (out / 'logs' / 'plant_simulator.log').read_text(errors='replace')
    assert 'run complete: 10000 samples' in log            # the loop ran to its end
    rec = (out / 'logs' / 'bag_recorder.log').read_text(errors='replace')
    assert rec.count('disk full at') == 1
    assert Path(out / 'logs').is_dir()
