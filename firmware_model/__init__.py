"""The firmware model: the event-driven GASSOM encoder in integers, as a chip would run it
(docs/firmware.md). ``encoder.FirmwareEncoder`` is the stage (``--encoder firmware``);
``formats`` holds every number format."""
