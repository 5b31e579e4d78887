"""``python -m hdtf3d ...``: the same command line as the ``hdtf3d`` script."""

from hdtf3d.cli import main

if __name__ == "__main__":
    main(prog_name="hdtf3d")
