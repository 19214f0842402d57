"""``python -m drivelab.claims`` (what users type): an alias of :mod:`drivelab.commands.claims`.

Imported, it is that module itself, so ``import drivelab.claims`` and the verb stay one module.
"""

import sys

from drivelab.commands import claims as _command

if __name__ == "__main__":
    sys.exit(_command.main())
sys.modules[__name__] = _command
