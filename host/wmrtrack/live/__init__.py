"""A run's live outputs, and a view of them: udp.py (each step or frame as JSON over UDP,
PlotJuggler's protocol; ``Streams``, every live output of a command on one clock),
foxglove.py (Foxglove's WebSocket server, the MCAP files' channels), ros2.py (the topics
on DDS under ROS 2's names; ros2_idl.py its types), view.py (`wmrtrack view`: the
receiving end of the UDP stream, drawn)."""
