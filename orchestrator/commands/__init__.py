"""Every subcommand of `fluidswarm`, one module each (docs/architecture.md, "Commands"):
its `add_arguments(parser)` and `main(args)`; orchestrator/cli.py imports only the one
chosen. options.py is what run and deploy share."""

from fluidswarm.common.exports import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(
    __name__,
    {
        name: name
        for name in (
            "agent",
            "deploy",
            "field",
            "fieldsvc",
            "render",
            "router",
            "run",
            "sweep",
            "validate",
            "view",
        )
    },
)
