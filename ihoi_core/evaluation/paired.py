"""Two `ihoi eval-rgbd` reports of the same samples (other weights), paired per sample:
`python -m ihoi_core.evaluation.paired NEW_REPORT OLD_REPORT` prints, per condition and mode,
the mean of NEW - OLD with a bootstrap 95% interval, for F@5, F@10 and the visible surface."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ihoi_core.evaluation.evaluate import bootstrap_mean

METRICS = ('f5', 'f10', 'visible5')


def paired_differences(new: list[dict], old: list[dict], seed: int = 0) -> list[dict]:
    """Per (condition, mode): n and {metric: (mean, lo, hi)} of new - old on the shared samples."""
    rng = np.random.default_rng(seed)
    old_by_key = {(r['sample'], r['condition'], r['mode']): r for r in old}
    groups: dict[tuple[str, str], list[tuple[dict, dict]]] = {}
    for record in new:
        key = (record['sample'], record['condition'], record['mode'])
        if key in old_by_key:
            groups.setdefault(key[1:], []).append((record, old_by_key[key]))
    rows = []
    for (condition, mode), pairs in groups.items():
        diffs = {m: bootstrap_mean(np.array([a[m] - b[m] for a, b in pairs], float), rng)
                 for m in METRICS}
        rows.append({'condition': condition, 'mode': mode, 'n': len(pairs), **diffs})
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='python -m ihoi_core.evaluation.paired',
                                     description=__doc__.split('\n')[0])
    parser.add_argument('new', type=Path,
                        help='report folder (per_sample.json) of the new weights')
    parser.add_argument('old', type=Path, help='report folder of the weights to compare with')
    args = parser.parse_args(argv)
    new, old = (json.loads((folder / 'per_sample.json').read_text())
                for folder in (args.new, args.old))
    columns = ['condition', 'mode', 'n', *(f'{m}: new - old' for m in METRICS)]
    print('| ' + ' | '.join(columns) + ' |\n|' + '---|' * len(columns))
    for r in paired_differences(new, old):
        cells = [r['condition'], r['mode'], str(r['n']),
                 *(f'{r[m][0]:+.3f} [{r[m][1]:+.3f}, {r[m][2]:+.3f}]' for m in METRICS)]
        print('| ' + ' | '.join(cells) + ' |')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
