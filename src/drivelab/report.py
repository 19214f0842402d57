"""``python -m drivelab.report`` (what users type): an alias of :mod:`drivelab.commands.report`.

Imported, it is that module itself, so ``import drivelab.report`` and the verb stay one module.
"""

import sys

from drivelab.commands import report as _command

if __name__ == "__main__":
    sys.exit(_command.main())
sys.modules[__name__] = _command
