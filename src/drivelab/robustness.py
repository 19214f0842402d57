"""``python -m drivelab.robustness`` (what users type): an alias of
:mod:`drivelab.commands.robustness`.

Imported, it is that module itself, so ``import drivelab.robustness`` and the verb stay one module.
"""

import sys

from drivelab.commands import robustness as _command

if __name__ == "__main__":
    sys.exit(_command.main())
sys.modules[__name__] = _command
