"""``python -m drivelab.rl``: :mod:`drivelab.commands.rl`."""

from drivelab.commands.rl import main

if __name__ == "__main__":
    main()
