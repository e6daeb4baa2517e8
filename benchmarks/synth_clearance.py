"""How deep the generator's people put chest, neck and head into the object they handle (issue 15).

Animates every object scenario of the built-in generator with the seeds and objects of
``tests/datasets/test_synth.py``'s ``scenes`` fixture (scenario k: ``default_rng(100 + k)``,
category ``CATEGORIES[k % 3]``) and prints, per scenario, the deepest point of the spine3, neck
and head joints inside the object mesh (exact signed distance by trimesh, mm; negative =
inside) and the largest wrist-to-target distance while a hand holds (mm). It uses only the
generator's public scene API and trimesh, so the same file runs on older checkouts (the
baseline: ``git worktree add OLD <rev>``, then run this script with OLD's install).

Usage: ``python benchmarks/synth_clearance.py``
"""

from __future__ import annotations

import numpy as np
import trimesh

from sketch2colab.datasets.synth.animate import animate_scene
from sketch2colab.datasets.synth.meshes import CATEGORIES, make_object
from sketch2colab.datasets.synth.scenarios import OBJECT_SCENARIOS, object_scene

UPPER = {"spine3": 9, "neck": 12, "head": 15}
WRISTS = (20, 21)


def scene_figures(k: int, name: str) -> tuple[dict[str, float], float]:
    """(deepest signed distance per upper-body joint, m; largest held-hand error, m) of scenario k."""
    rng = np.random.default_rng(100 + k)
    asset = make_object(CATEGORIES[k % 3], "obj001", rng)
    scene = animate_scene(object_scene(name, rng, 15.0, asset))
    mesh = trimesh.Trimesh(asset.vertices, asset.faces, process=False)
    tf = scene.script.object_transforms  # (N, 4, 4) world-from-object
    depth = {j: np.inf for j in UPPER}
    hand = 0.0
    for person, body in zip(scene.script.people, scene.bodies):
        for joint, index in UPPER.items():
            local = np.einsum("nji,nj->ni", tf[:, :3, :3], body.positions[:, index] - tf[:, :3, 3])
            depth[joint] = min(depth[joint], float(-trimesh.proximity.signed_distance(mesh, local).max()))
        for h, wrist in enumerate(WRISTS):
            held = person.weights[h] >= 1.0 - 1e-9
            if held.any():
                err = np.linalg.norm(body.positions[held, wrist] - person.targets[h, held], axis=-1)
                hand = max(hand, float(err.max()))
    return depth, hand


def main() -> None:
    print(f"{'scenario':14}" + "".join(f"{j + ' mm':>11}" for j in UPPER) + f"{'hand err mm':>13}")
    worst = np.inf
    inside = []
    for k, name in enumerate(OBJECT_SCENARIOS):
        depth, hand = scene_figures(k, name)
        print(f"{name:14}" + "".join(f"{1e3 * depth[j]:>11.1f}" for j in UPPER) + f"{1e3 * hand:>13.1f}", flush=True)
        deepest = min(depth.values())
        worst = min(worst, deepest)
        if depth["head"] < 0:
            inside.append((name, 1e3 * depth["head"]))
    print(f"\ndeepest chest / neck / head point over {len(OBJECT_SCENARIOS)} scenarios: {1e3 * worst:.1f} mm "
          f"(negative: inside the object)")
    print(f"scenarios with the head joint inside the object: {len(inside)}"
          + (f" ({', '.join(f'{n} {d:.0f} mm' for n, d in inside)})" if inside else ""))


if __name__ == "__main__":
    main()
