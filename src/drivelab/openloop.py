"""``python -m drivelab.openloop`` (what users type): an alias of :mod:`drivelab.commands.openloop`.

Imported, it is that module itself, so ``import drivelab.openloop`` and the verb stay one module.
"""

import sys

from drivelab.commands import openloop as _command

if __name__ == "__main__":
    sys.exit(_command.main())
sys.modules[__name__] = _command
