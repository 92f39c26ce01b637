"""`workpiece-grasp demo`, one whole pick cycle end to end, as a user runs it."""
import json
import subprocess
import sys

import pytest


@pytest.mark.usefixtures('ros_domain')
def test_demo_one_cycle_picks_places_and_welds(tmp_path):
    report = tmp_path / 'report'
    result = subprocess.run([sys.executable, '-m', 'workpiece_grasp.cli', 'demo', '--cycles',
                             '1', '--seed', '0', '--report', str(report)],
                            capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    metrics = json.loads((report / 'metrics.json').read_text())
    cycle = metrics['cycles'][0]
    logs = ''.join(f'--- {log.name}\n' + '\n'.join(log.read_text().splitlines()[-12:])
                   for log in sorted((report / 'logs').glob('*.log')))
    assert cycle['success'], f'{cycle}\n{result.stdout[-2000:]}\n{logs}'
    assert cycle['seal_held'] and cycle['welded']
    assert cycle['placement_error']['m'] <= 0.002 and cycle['placement_error']['deg'] <= 2.0
    assert set(cycle['stage_seconds']) >= {'capture', 'segmentation', 'cloud',
                                           'planes_grasp', 'motion'}
    for name in cycle['pictures']:
        assert (report / name).stat().st_size > 1000
    assert 'cycle0_capture.png' in cycle['pictures']
    assert all(code == 0 for code in metrics['exit_codes'].values())
    assert 'seed' in result.stdout and 'picked, placed and welded' in result.stdout


@pytest.mark.usefixtures('ros_domain')
def test_ctrl_c_stops_every_node_cleanly(tmp_path):
    import signal
    import time
    report = tmp_path / 'report'
    proc = subprocess.Popen([sys.executable, '-u', '-m', 'workpiece_grasp.cli', 'demo',
                             '--cycles', '5', '--report', str(report), '--no-pick'],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 300
    seen = ''
    while 'all nodes up' not in seen and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        seen += line
    assert 'all nodes up' in seen, seen
    proc.send_signal(signal.SIGINT)   # what Ctrl-C in the terminal does
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, seen + out
    metrics = json.loads((report / 'metrics.json').read_text())
    assert metrics['exit_codes'] and all(c == 0 for c in metrics['exit_codes'].values()), \
        metrics['exit_codes']
