"""logbook: crash-safe MCAP flight logs on local storage, and their offload (layout and figures: README "Logbook").

recorder   the service: Recorder (RecordingControl), queue, writer thread, segments, storage guard
mcapfile   one MCAP file being written: channels, timed flush + fsync, sha256, sealing after errors
mcap_shims zstd level and a faster message path for mcap 1.6.0's writer (pinned, tested)
channels   the channel table: catalogue records as JSON, images as foxglove_msgs/msg/RawImage
images     RawImage CDR, crop windows and mosaics, 16UC1 depth
fastjson   the catalogue's JSON encoding, byte-identical and faster
manifest   segment folders and manifest.json
scan       tolerant record-level reader: CRC per chunk, skips damage, stops cleanly at a torn end
repair     rebuild unfinished or damaged files, keep originals as .partial
storage    free space, used bytes, pruning
inspect    summaries for list/info; export: measurement CSV; offload: HTTP serve/pull; cli: `aerodisp logs`
synth      synthetic workload for the benchmark and the power-cut tests
"""
