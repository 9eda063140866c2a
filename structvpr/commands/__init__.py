"""The command line's commands, one module a stage or pipeline, each with `register(subparsers)`
(its subcommands, their options and the functions that map them to the stage's config);
`options` holds what several share. structvpr.cli puts them together."""
