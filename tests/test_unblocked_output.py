"""UnblockedOutput: a run's writes never wait for a reader (runs/unblocked_output.py)."""

import os
import sys
import threading

from drake_pathfollow.runs.unblocked_output import QueuedStream, UnblockedOutput


def test_writes_to_a_pipe_nobody_reads_return_and_arrive_in_order_once_it_is_read():
    read_end, write_end = os.pipe()
    target = os.fdopen(write_end, "w")
    stream = QueuedStream(target)
    lines = [f"line {i} " + "x" * 100 + "\n" for i in range(2000)]  # 200 kB, a pipe's 3x
    writer = threading.Thread(target=lambda: [stream.write(line) for line in lines])
    writer.start()
    # Every write returned with nothing read (the pipe holds 64 kB).
    writer.join(timeout=30)
    assert not writer.is_alive()
    received = []
    reader = threading.Thread(target=_ReadAll, args=(read_end, received))
    reader.start()
    stream.Close()
    target.close()
    reader.join(timeout=30)
    assert b"".join(received).decode() == "".join(lines)
    assert stream.dropped == 0


def _ReadAll(fd, into):
    while True:
        chunk = os.read(fd, 65536)
        if not chunk:
            os.close(fd)
            return
        into.append(chunk)


def test_a_queue_beyond_its_bound_drops_the_newest_and_counts_them():
    read_end, write_end = os.pipe()
    target = os.fdopen(write_end, "w")
    # The writer thread blocks on the first write that fills the pipe; the rest queue.
    stream = QueuedStream(target, max_queued=10)
    big = "y" * 70000
    for _ in range(30):
        stream.write(big)
    assert stream.dropped >= 30 - 10 - 2
    received = []
    reader = threading.Thread(target=_ReadAll, args=(read_end, received))
    reader.start()
    stream.Close()
    target.close()
    reader.join(timeout=30)
    assert len(b"".join(received)) == (30 - stream.dropped) * len(big)


def test_a_closed_stream_takes_the_writes_and_the_real_ones_come_back(capsys):
    stream = QueuedStream(None)
    assert stream.write("nothing") == len("nothing")
    stream.Close()
    real = sys.stdout
    with UnblockedOutput() as (out, err):
        assert sys.stdout is out and sys.stderr is err
        print("said through the queue")
    assert sys.stdout is real
    assert "said through the queue" in capsys.readouterr().out


def test_a_reader_gone_ends_the_writes_without_an_error_in_the_run():
    read_end, write_end = os.pipe()
    target = os.fdopen(write_end, "w")
    os.close(read_end)
    stream = QueuedStream(target)
    for _ in range(5):
        stream.write("to nobody\n")
    stream.Close()
    assert stream.dropped >= 1
    try:
        target.close()
    except BrokenPipeError:
        pass
