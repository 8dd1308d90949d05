"""Teacher forcing in the live loop: the expert drives an episode through `etclip debug` (every step taken over
with the expert's action, as `act`), and the policy, which still sees each step, says what it would have done.
Prints each episode's agreement with the expert, then the overall agreement and the agreement by step index.

    python3 live_teacher_forcing.py RESULTS.jsonl POLICY N SPLIT     # the first N episode ids of RESULTS.jsonl

Run from the etclip checkout (it calls target/release/etclip); ALFRED_ROOT names the ALFRED data.
"""
import collections
import json
import os
import re
import subprocess
import sys

NAV = {"MoveAhead": "MoveAhead_25", "RotateLeft": "RotateLeft_90", "RotateRight": "RotateRight_90",
       "LookDown": "LookDown_15", "LookUp": "LookUp_15"}


def expert_commands(traj):
    """`act` lines for the expert's low actions, and the action each names."""
    cmds, names = [], []
    for a in traj["plan"]["low_actions"]:
        api = a["api_action"]
        act = api["action"]
        if act in NAV:
            cmds.append("act " + NAV[act])
            names.append(NAV[act])
        else:
            target = api.get("receptacleObjectId") if act == "PutObject" else api.get("objectId")
            cmds.append(f"act {act} {target}")
            names.append(act)
    return cmds, names


def main(results, policy, n, split):
    root = os.environ.get("ALFRED_ROOT", "../shared/alfred")
    ids = [json.loads(line)["id"] for line in open(results)][:n]
    agree, seen = collections.Counter(), collections.Counter()
    for eid in ids:
        task = eid.split(":")[0]
        traj = json.load(open(f"{root}/data/json_2.1.0/{split}/{task}/traj_data.json"))
        cmds, names = expert_commands(traj)
        out = subprocess.run(["target/release/etclip", "debug", eid, "--split", split, "--policy", policy],
                             input="\n".join(cmds + ["quit"]) + "\n", capture_output=True, text=True, check=True).stdout
        chosen = re.findall(r"\[manual; the policy chose (\S+)\]", out)
        hits = [c == e for c, e in zip(chosen, names)]
        for t, hit in enumerate(hits):
            seen[min(t, 10)] += 1
            agree[min(t, 10)] += hit
        print(f"{eid}: {sum(hits)} of {len(hits)} steps agree", flush=True)
    print(f"overall {sum(agree.values()) / sum(seen.values()):.3f} of {sum(seen.values())} steps")
    print("by step (10 = 10 and later):", {t: round(agree[t] / seen[t], 2) for t in sorted(seen)})


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4])
