"""Reader example for an `ihoi batch` dataset: one joint angle over time, per bag.

    python docs/batch/plot_joint.py OUT/frames.parquet index_pip_y plot.png
"""
import json
import sys

import matplotlib
import numpy as np
import pyarrow.parquet as pq

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402

path, joint, png = sys.argv[1:4]
table = pq.read_table(path)  # or: pandas.read_parquet(path); polars.read_parquet(path)
names = json.loads(table.schema.metadata[b'ihoi.joint_names'])
rows = table.to_pylist()
figure, axes = plt.subplots(figsize=(7, 3))
for bag in sorted({row['bag'] for row in rows}):
    hand0 = [row for row in rows if row['bag'] == bag and row['hand_index'] == 0]
    t0 = min(row['stamp_ns'] for row in rows if row['bag'] == bag)
    seconds = np.array([(row['stamp_ns'] - t0) / 1e9 for row in hand0])
    angle = np.array([row['joint_angles'][names.index(joint)] for row in hand0])
    axes.plot(seconds, np.degrees(angle), 'o-', label=bag)
axes.set(xlabel='time since the bag\'s first frame (s)', ylabel=f'{joint} (degrees)',
         title=f'{joint} of the first hand per frame')
axes.legend(fontsize=7)
figure.tight_layout()
figure.savefig(png, dpi=100)
print(f'{png}: {len(rows)} rows, {sum(row["hand_index"] >= 0 for row in rows)} with a hand')
