"""User-facing errors: one paragraph a researcher can act on, raised before any training starts."""

from __future__ import annotations


class DrivelabError(Exception):
    """Base class of every error drivelab reports to a user without a traceback.

    Subclasses take a single message so that they pickle cleanly across joblib workers.
    """


class PluginError(DrivelabError):
    """A plugin could not be found, was offered twice, or failed to import."""


class UnknownPluginError(PluginError):
    """No installed distribution offers the requested name in the group."""


class DuplicatePluginError(PluginError):
    """Two distributions offer the same name in one group."""


class PluginImportError(PluginError):
    """The plugin's module raised while being imported."""


class CompositionError(DrivelabError):
    """The model described by the YAML cannot be built: bad arguments or mismatched widths."""


class DataError(DrivelabError):
    """Training data is missing, corrupt or does not match what the model expects."""


class DivergenceError(DrivelabError):
    """Training diverged: a loss term or a final metric is not finite (NaN or infinite)."""


class ConfigError(DrivelabError):
    """One or more problems in a command's config, found before any work started."""


class OutputDirError(DrivelabError):
    """A directory the command writes to is not writable or has too little free space."""


class InputFileError(DataError):
    """A file a command reads is missing, a directory, empty, truncated or not of its kind
    (a checkpoint, a manifest, a shard, a vocabulary, a result JSON)."""


class ConfigFileError(ConfigError):
    """A config or study file (YAML) that cannot be read or parsed: the file and line."""


class RunDirInUseError(OutputDirError):
    """Another live process holds the directory (run dir, job folder, dataset) this command
    would write into (drivelab.runs.hold_dir)."""
