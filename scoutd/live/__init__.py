"""The robot in Foxglove: standard channels (``channels``), the WebSocket live view
(``server``) and driving from the browser's Teleop panel (``teleop``)."""
