"""``python -m drivelab.evaluate`` (what users type): an alias of :mod:`drivelab.commands.evaluate`.

Imported, it is that module itself, so ``import drivelab.evaluate`` and the verb stay one module.
"""

import sys

from drivelab.commands import evaluate as _command

if __name__ == "__main__":
    sys.exit(_command.main())
sys.modules[__name__] = _command
