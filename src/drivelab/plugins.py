"""``python -m drivelab.plugins`` (what users type): an alias of :mod:`drivelab.commands.plugins`.

Imported, it is that module itself, so ``import drivelab.plugins`` and the verb stay one module.
"""

import sys

from drivelab.commands import plugins as _command

if __name__ == "__main__":
    sys.exit(_command.main())
sys.modules[__name__] = _command
