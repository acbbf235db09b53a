"""What drives a board or an emulator over the wire: the C core's frames (cframes), capture
and replay, processor-in-the-loop on QEMU or a board (pil, profiling, gdb_remote), the
firmware application on the host board (host_app) and behind a socket or a pty
(virtual_board), and the commands that operate a board (operate)."""
