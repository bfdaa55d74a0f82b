"""`python -m occlusion_cli` runs the `occlude` command."""

from occlusion_cli.cli.main import main

if __name__ == "__main__":
    main()
