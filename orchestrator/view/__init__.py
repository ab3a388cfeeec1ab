"""The live view (docs/view.md): frames from a run to a browser.

- frame: the frame's binary layout, encoded and strictly decoded;
- scene: what does not change during a run (domain, band, curve, arrows), as JSON;
- publisher: the orchestrator's side, a FrameSink that publishes frames over zenoh at the
  rate a viewer asks and answers scene queries;
- sources: where a server's frames come from, a run over zenoh or a record;
- server: the WebSocket and HTTP server, one frame slot per browser tab;
- page/: the HTML page and its plain JavaScript.
"""

from fluidswarm.common.exports import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(
    __name__,
    {
        "Frame": "frame",
        "decode_frame": "frame",
        "encode_frame": "frame",
        "build_scene": "scene",
        "ViewPublisher": "publisher",
        "LiveSource": "sources",
        "RecordSource": "sources",
        "ViewServer": "server",
        "BackgroundView": "remote",
        "open_remote": "remote",
        "DEFAULT_PORT": "address",
    },
)
