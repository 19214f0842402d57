"""``python -m drivelab.dagger`` (what users type): an alias of :mod:`drivelab.commands.dagger`.

Imported, it is that module itself, so ``import drivelab.dagger`` and the verb stay one module.
"""

import sys

from drivelab.commands import dagger as _command

if __name__ == "__main__":
    sys.exit(_command.main())
sys.modules[__name__] = _command
