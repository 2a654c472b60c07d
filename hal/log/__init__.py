"""The footfall log format: record declarations (``records``), how a declaration gives packer,
unpacker, schema and decoder (``fields``), Foxglove's schemas (``foxglove``), the two message
encodings, protobuf and JSON (``proto``: descriptors generated from the declarations), and the
reader (``reader``, through the ``mcap`` library, either encoding). The HAL's replay backend and
the runtime's recorder and tools all use this one definition."""
