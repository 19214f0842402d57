"""``python -m drivelab.train`` (what users type): an alias of :mod:`drivelab.commands.train`.

Imported, it is that module itself, so ``import drivelab.train`` and the verb stay one module.
"""

import sys

from drivelab.commands import train as _command

if __name__ == "__main__":
    sys.exit(_command.main())
sys.modules[__name__] = _command
