"""Test helper (not a test): write messages into a bag forever; after each chunk reaches
the file, print how many messages are in the file so far ("flushed N").

    python kill_writer.py BAG_DIR FLUSH_INTERVAL COMPRESSION
"""
import sys
import time

from mre_control.bag.writer import BagWriter


def main() -> int:
    path, flush_interval, compression = sys.argv[1], float(sys.argv[2]), sys.argv[3]
    writer = BagWriter(path, compression=compression, flush_interval=flush_interval,
                       chunk_size=64 * 1024)
    writer.add_topic('/counter', 'std_msgs/msg/UInt32')
    written_size = writer.current_file.stat().st_size
    k = 0
    t0 = time.time_ns()
    while True:
        payload = b'\x00\x01\x00\x00' + k.to_bytes(4, 'little')   # CDR of std_msgs/UInt32
        writer.write('/counter', payload, t0 + k * 1_000_000)
        k += 1
        if k % 100 == 0:
            writer.tick()
        size = writer.current_file.stat().st_size
        if size != written_size:
            written_size = size
            # all k messages written so far are in the file now
            print(f'flushed {k}', flush=True)
        if k % 100 == 0:
            time.sleep(0.001)


if __name__ == '__main__':
    sys.exit(main())
