# drivelab's --help (every command: python -m drivelab.train --help, evaluate, rl, ...): the
# config groups and options the command can pick, the plugins' config folders included
# (drivelab.config.cli lists them; groups the configs include themselves are left out), then
# the config it composes. Hydra's own help: --hydra-help.
header: |
  drivelab: compose the command's config from the groups below (group=option, e.g.
  scale=smoke) and override any key (key=value); README.md, "Configs".
footer: |
  Plugins and their config folders: python -m drivelab.plugins. Hydra's flags: --hydra-help.
template: |
  ${hydra.help.header}
  == Configuration groups ==
  Compose your configuration from those groups (group=option)

  $APP_CONFIG_GROUPS

  == Config ==
  Override anything in the config (foo.bar=value)

  $CONFIG

  ${hydra.help.footer}
