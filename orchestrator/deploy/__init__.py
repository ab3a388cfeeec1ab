"""`fluidswarm deploy` (docs/deploy.md, docs/scale.md): the image built from what is
installed, the scenario folder, the deployment as a compose project or a Docker Swarm
stack, the orchestrator's container followed. Every name loads on first use."""

from fluidswarm.common.exports import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(
    __name__,
    {
        "ComposeProject": "compose",
        "SwarmStack": "swarm",
        "manager_node": "swarm",
        "Folder": "folder",
        "OrchestratorContainer": "container",
        "DeployError": "image",
        "ensure_image": "image",
    },
)
