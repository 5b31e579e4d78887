"""``python -m hdtf3d ...``: the same command line as the ``hdtf3d`` script."""

from hdtf3d.entry import run

if __name__ == "__main__":
    run()
