"""Copy the animal photos of the face-plausibility checks out of two public repositories' git history.

``python scripts/animal_faces.py LIVEPORTRAIT_GIT STARGAN_V2_GIT OUT_DIR`` (clones of
github.com/KwaiVGI/LivePortrait and github.com/clovaai/stargan-v2; bare clones work). Each file is read
at the pinned commit (``git show``), so the set is the one docs/in-the-wild.md was measured on. They are
test media, not part of the project: LivePortrait's example images come with an MIT-licensed repository
whose pictures' own rights are not stated; the AFHQ images are CC BY-NC 4.0 (Choi et al., StarGAN v2).
Point ``HDTF3D_ANIMAL_MEDIA`` at OUT_DIR to run ``tests/pipelines/test_track_plausibility.py`` on them.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

LIVEPORTRAIT = "1986663be3b6902605d32200c01f4bfd36cda83d"
STARGAN_V2 = "875b70a150609e8a678ed8482562e7074cdce7e5"
#: (repository, commit, path): the capuchin, the Shibas, a dog and a cat of LivePortrait's examples;
#: the AFHQ dogs and cat the face detector finds
FILES = (
    *((0, LIVEPORTRAIT, f"assets/examples/source/s{n}.jpg") for n in (22, 25, 30, 31, 32, 39)),
    *((1, STARGAN_V2, f"assets/representative/afhq/{p}.jpg") for p in (
        "ref/cat/pixabay_cat_001479", "ref/dog/pixabay_dog_000357", "ref/dog/pixabay_dog_000409",
        "src/dog/pixabay_dog_001082", "src/dog/flickr_dog_000094", "src/dog/pixabay_dog_002066")),
)  # fmt: skip


def main(argv: list[str]) -> int:
    if len(argv) != 3:
        print(__doc__, file=sys.stderr)
        return 2
    repos, out = (Path(argv[0]), Path(argv[1])), Path(argv[2])
    out.mkdir(parents=True, exist_ok=True)
    for repo, commit, path in FILES:
        data = subprocess.run(["git", "-C", str(repos[repo]), "show", f"{commit}:{path}"], check=True,
                              capture_output=True).stdout  # fmt: skip
        name = path.split("/")[-1] if repo == 0 else "afhq_" + path.split("/")[-1]
        (out / name).write_bytes(data)
    print(f"{len(FILES)} photos in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
