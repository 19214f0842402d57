"""``python -m drivelab.collect`` (what users type): an alias of :mod:`drivelab.commands.collect`.

Imported, it is that module itself, so ``import drivelab.collect`` and the verb stay one module.
"""

import sys

from drivelab.commands import collect as _command

if __name__ == "__main__":
    sys.exit(_command.main())
sys.modules[__name__] = _command
