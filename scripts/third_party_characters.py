"""Third-party skinned characters through clothgen, as a user would bring them (issue 40): each file is read, its
skeleton mapped, its colliders fitted, and the run planned with the default shirt (`plan_run`: the placement and
bind-pose checks); with --poses N a preview dataset of N poses is settled and a contact sheet rendered to look at.
One row per character: what the header says (map, capsules, bones without a collider) and the outcome, ok or the
one line the run stops with.

    python scripts/third_party_characters.py --dir chars/            # every .glb/.gltf/.usd* in chars/
    python scripts/third_party_characters.py --download --dir chars/  # first fetch SAMPLES (needs the network)

SAMPLES are permissively licensed characters from the Khronos glTF sample assets (licences as their pages state);
the files are not in this repository: this machine and the GPU machine have no network.
"""

from __future__ import annotations

import argparse
import glob
import os
import sys
import urllib.request

KHRONOS = "https://raw.githubusercontent.com/KhronosGroup/glTF-Sample-Assets/main/Models"
# these 1.2 m figures' skeletons have no spine2 or collars: the sampled joints are the ones they have
SMALL_FIGURE = [("poses.joints=['spine1', 'spine3', 'neck', 'left_shoulder', 'right_shoulder', 'left_elbow', "
                 "'right_elbow']")]
# file name -> (url, licence, what to expect, the config edits a user sets for it)
SAMPLES = {
    "CesiumMan.glb": (f"{KHRONOS}/CesiumMan/glTF-Binary/CesiumMan.glb", "CC-BY 4.0 (Cesium)",
                      "a Z_UP node above the skeleton; joint_0..18 (mapped by shape); unnormalised weights",
                      SMALL_FIGURE),
    "RiggedFigure.glb": (f"{KHRONOS}/RiggedFigure/glTF-Binary/RiggedFigure.glb", "CC-BY 4.0 (Cesium)",
                         "a low-poly figure, COLLADA-converted, joint_0..18; unnormalised weights", SMALL_FIGURE),
    "BrainStem.glb": (f"{KHRONOS}/BrainStem/glTF-Binary/BrainStem.glb", "CC-BY 4.0 (Keith Hunter)",
                      "a robot of many rigid parts, several skinned meshes", []),
    "Fox.glb": (f"{KHRONOS}/Fox/glTF-Binary/Fox.glb", "CC0 (model) / CC-BY 4.0 (rig)",
                "a quadruped: must stop with one line, not settle", []),
}
SUFFIXES = (".glb", ".gltf", ".usd", ".usda", ".usdc", ".usdz")


def download(folder: str) -> None:
    os.makedirs(folder, exist_ok=True)
    for name, (url, licence, _, _) in SAMPLES.items():
        path = os.path.join(folder, name)
        if not os.path.isfile(path):
            print(f"fetching {name} ({licence})", file=sys.stderr)
            urllib.request.urlretrieve(url, path + ".part")
            os.replace(path + ".part", path)


def try_character(path: str, out: str, poses: int, edits: list[str]) -> tuple[str, list[str]]:
    """(outcome, header lines): 'ok', 'ok: N of M poses ok' with --poses, or the one line the run stopped with."""
    from pipeline.config import load_config
    from pipeline.dataset.character import load_character
    from pipeline.errors import UserError

    over = [f"character.path='{path}'", "run.device='cpu'", "run.mode='preview'", f"poses.preview_count={max(poses, 1)}",
            f"output.dir='{out}'", "output.usd=false", *edits]
    header: list[str] = []
    try:
        cfg = load_config("configs/tshirt.toml" if os.path.isfile("configs/tshirt.toml") else None, over)
        header = load_character(cfg).describe()
        if poses <= 0:
            from pipeline.dataset.run import plan_run

            plan_run(cfg)
            return "ok (planned)", header
        from pipeline.cli import main as clothgen
        from pipeline.dataset.run import run_dataset

        summary = run_dataset(cfg, show_progress=False)
        s = summary["sets"]["random"]
        clothgen(["render", "--cache", os.path.join(out, "dataset.h5"), "--out", os.path.join(out, "sheet.png")])
        return f"ok: {s['ok']} of {s['poses']} poses ok (look: {out}/sheet.png)", header
    except UserError as exc:
        return f"stopped: {exc}", header


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dir", required=True, help="folder of character files")
    ap.add_argument("--download", action="store_true", help="fetch SAMPLES into --dir first (needs the network)")
    ap.add_argument("--poses", type=int, default=0, help="settle this many preview poses each (0: plan only)")
    ap.add_argument("--out", default="out/third_party", help="one output folder per character under this")
    ap.add_argument("--set", action="append", default=[], help="a config edit for every character (KEY=VALUE)")
    args = ap.parse_args(argv)
    if args.download:
        download(args.dir)
    files = sorted(p for p in glob.glob(os.path.join(args.dir, "*")) if p.lower().endswith(SUFFIXES))
    if not files:
        print(f"{args.dir}: no character files ({', '.join(SUFFIXES)})", file=sys.stderr)
        return 2
    print("| character | licence | outcome |\n| --- | --- | --- |")
    for path in files:
        name = os.path.basename(path)
        _, licence, _, edits = SAMPLES.get(name, ("", "?", "", []))
        outcome, header = try_character(path, os.path.join(args.out, os.path.splitext(name)[0]), args.poses,
                                        edits + args.set)
        print(f"| {name} | {licence} | {outcome} |")
        for line in header:
            print(f"|   | | {line} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
