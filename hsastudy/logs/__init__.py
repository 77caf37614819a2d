"""The trial log: its topics and messages, the MCAP writer and reader, the live stream."""
