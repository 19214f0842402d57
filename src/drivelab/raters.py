"""``python -m drivelab.raters`` (what users type): an alias of :mod:`drivelab.commands.raters`.

Imported, it is that module itself, so ``import drivelab.raters`` and the verb stay one module.
"""

import sys

from drivelab.commands import raters as _command

if __name__ == "__main__":
    sys.exit(_command.main())
sys.modules[__name__] = _command
