"""f32 against bf16 validation, from the database of experiments/sweeps/bf16_validation.toml.

    python3 koopman/bench/bf16_validation.py bf16val.db

For each pair of jobs that differ only in `training.validation_precision`: per validation check,
the relative difference of `val_loss` (bf16 over f32) and whether the check's decision (a new
best or not, what early stopping counts) agrees; the check each kept, the epochs each ran, and
the test error. Then early stopping replayed on the two curves at smaller patiences. Standard
library only.
"""
import sqlite3, sys, statistics
db = sqlite3.connect(sys.argv[1])
jobs = db.execute("select j.id, j.system, j.group_name, j.model, j.validation_precision, j.seed, r.best_epoch, r.epochs, r.state_pred_loss from jobs j join results r on r.job_id = j.id order by j.id").fetchall()
by = {}
for j in jobs:
    by.setdefault((j[1], j[2], j[3], j[5]), {})[j[4]] = j
def curve(job):
    return dict(db.execute("select step, value from metrics where job_id = ? and name = 'val_loss' order by step", (job,)).fetchall())
def decisions(c):
    best, out = float('inf'), {}
    for s in sorted(c):
        out[s] = c[s] < best
        best = min(best, c[s])
    return out
print("| system | group | model | seed | checks | val_loss bf16/f32 - 1: median, max abs | decisions agreeing | kept check f32 / bf16 | epochs run | test f32 | test bf16 |")
print("|---|---|---|---|---|---|---|---|---|---|---|")
for k, p in sorted(by.items()):
    if 'f32' not in p or 'bf16' not in p: continue
    a, b = p['f32'], p['bf16']
    ca, cb = curve(a[0]), curve(b[0])
    common = sorted(set(ca) & set(cb))
    rel = [cb[s] / ca[s] - 1 for s in common]
    da, dbb = decisions(ca), decisions(cb)
    agree = sum(da[s] == dbb[s] for s in common)
    print(f"| {k[0]} | {k[1]} | {k[2]} | {k[3]} | {len(common)} | {statistics.median(rel):+.3%}, {max(abs(r) for r in rel):.3%} | {agree} of {len(common)} | {a[6]} / {b[6]} | {a[7]} / {b[7]} | {a[8]:.6f} | {b[8]:.6f} |")

# Early stopping replayed on the two curves at smaller patiences: the training does not depend
# on the validation, so the kept checks (and, where they agree, the test errors) are those a
# run with that patience would give.
def stop(c, patience):
    best, kept, bad = float('inf'), None, 0
    for s in sorted(c):
        if c[s] < best:
            best, kept, bad = c[s], s, 0
        else:
            bad += 1
            if bad >= patience:
                return kept, s
    return kept, max(c)
print()
print("| system | group | model | " + " | ".join(f"patience {p}: kept (stopped) f32 / bf16" for p in (3, 5, 10, 20)) + " |")
print("|---|---|---|" + "---|" * 4)
for k, p in sorted(by.items()):
    if 'f32' not in p or 'bf16' not in p: continue
    ca, cb = curve(p['f32'][0]), curve(p['bf16'][0])
    cells = []
    for pat in (3, 5, 10, 20):
        (ka, sa), (kb, sb) = stop(ca, pat), stop(cb, pat)
        cells.append(f"{ka} ({sa}) / {kb} ({sb})" + ("" if ka == kb else " **differ**"))
    print(f"| {k[0]} | {k[1]} | {k[2]} | " + " | ".join(cells) + " |")
