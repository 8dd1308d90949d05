"""Ships a recipe's checkpoint into checkpoints/<name>/: the files a closed-loop run needs (config, words,
model and backbone weights; no optimiser state), and scores.json with where it came from (the recipe's
preset, seed, stage commands and wall times, the code version), its scores on the recipe's evaluations,
and the per-episode outcomes of a few short evaluations that tests/shipped_checkpoint.rs reruns.

    python3 tools/ship_checkpoint.py runs/cpu1h-s1 --name et-cpu-1h-s1 [--check-every 69]

When the evaluator changes, a shipped checkpoint is scored again in place: its evaluations are taken from
full `etclip eval` runs (one folder per split, named by it) and its checks are rerun; where it came from stays.

    python3 tools/ship_checkpoint.py --rescore EVAL_DIR/valid_seen EVAL_DIR/valid_unseen --name et-cpu-1h-s1

The checks: both of the embedded episodes' splits always; ALFRED's valid_seen and valid_unseen where
ALFRED_ROOT (else ../shared/alfred) exists. Each records its `etclip eval` arguments, so the test runs
exactly what made it.
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
ALFRED = Path(os.environ.get("ALFRED_ROOT", REPO.parent / "shared" / "alfred"))
FILES = ["config.json", "words.json", "model.safetensors", "backbone.safetensors"]
OUTCOME = ["id", "status", "success", "completed", "total", "decisions", "end"]
SCORES = ["episodes", "errors", "sr", "gc", "plw_sr", "plw_gc"]


def checks(every):
    """Every `every`-th episode of a split (`--shard 0/N` deals round-robin), so a check spans its floor plans."""
    env = ["--obstruction-fix", "--max-steps", "1000"]
    # 14 trajectories x 3 annotations per split: annotation 0 of each
    for split in ["valid_seen", "valid_unseen"]:
        yield f"embedded {split}", ["--episodes", "episodes", "--split", split, "--shard", "0/3", *env]
    if ALFRED.exists():
        for split in ["valid_seen", "valid_unseen"]:
            yield f"ALFRED {split}", ["--alfred", "--split", split, "--shard", f"0/{every}", *env]


def run_check(etclip, policy, args):
    """Per-episode outcomes of one check; `--alfred` stands for the ALFRED root, never written to the file."""
    with tempfile.TemporaryDirectory() as tmp:
        argv = [a for a in args if a != "--alfred"] + (["--alfred-root", str(ALFRED)] if "--alfred" in args else [])
        cmd = [etclip, "eval", "--policy", str(policy), *argv, "--workers", "1", "--out", f"{tmp}/eval", "-q"]
        subprocess.run(cmd, check=True, cwd=REPO, env={**os.environ, "RAYON_NUM_THREADS": "1"})
        lines = [json.loads(l) for l in open(f"{tmp}/eval/results.jsonl")]
    return [{k: line.get(k) for k in OUTCOME} for line in sorted(lines, key=lambda l: l["id"])]


def evaluations(dirs):
    """The scores of full evaluations, by split (each folder's name)."""
    out = {}
    for d in dirs:
        s = json.loads((d / "summary.json").read_text())
        out[d.name] = {k: s[k] for k in SCORES} | {"settings": s["settings"]}
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("recipe", type=Path, nargs="?", help="an `etclip recipe --eval` folder (recipe.json, et/, eval/)")
    ap.add_argument("--name", required=True)
    ap.add_argument("--rescore", type=Path, nargs="+", metavar="EVAL_DIR",
                    help="score the shipped checkpoint again from these eval folders (named by split), rerunning the checks")
    ap.add_argument("--check-every", type=int, default=69, help="ALFRED checks take every N-th episode (12 of 821)")
    ap.add_argument("--etclip", default=str(REPO / "target" / "release" / "etclip"))
    a = ap.parse_args()
    out = REPO / "checkpoints" / a.name
    version = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=REPO, capture_output=True, text=True).stdout.strip()
    run_checks = lambda: [{"name": n, "args": args, "episodes": run_check(a.etclip, out.relative_to(REPO), args)}
                          for n, args in checks(a.check_every)]
    if a.rescore:
        scores = json.loads((out / "scores.json").read_text())
        scores |= {"scored_by": version, "evaluations": evaluations(a.rescore), "checks": run_checks()}
        (out / "scores.json").write_text(json.dumps(scores, indent=1) + "\n")
        print(f"{out}: scored again; scores.json with {len(scores['checks'])} checks")
        return
    if a.recipe is None:
        sys.exit("give the recipe folder to ship, or --rescore EVAL_DIR... for one already shipped")

    record = json.loads((a.recipe / "recipe.json").read_text())
    run = a.recipe / "et"
    ckpt = run / (run / "latest").read_text().strip()
    out.mkdir(parents=True, exist_ok=True)
    for f in FILES:
        shutil.copyfile(ckpt / f, out / f)
    size = sum((out / f).stat().st_size for f in FILES)
    if size > 20 << 20:
        sys.exit(f"{out}: {size / 2**20:.1f} MB, over the 20 MB a shipped checkpoint may take")

    scores = {
        "checkpoint": a.name,
        "made_by": f"etclip recipe --preset {record['preset']['name']} --seed {record['seed']} --eval",
        "epoch_folder": ckpt.name,
        "code_version": version,
        "preset": record["preset"],
        "seed": record["seed"],
        "stages": [{"name": d["stage"]["name"], "seconds": round(d["seconds"])} for d in record["done"]],
        "evaluations": evaluations(sorted(p.parent for p in (a.recipe / "eval").glob("*/summary.json"))),
        "checks": run_checks(),
    }
    (out / "scores.json").write_text(json.dumps(scores, indent=1) + "\n")
    print(f"{out}: {size / 2**20:.1f} MB; scores.json with {len(scores['checks'])} checks")


if __name__ == "__main__":
    main()
