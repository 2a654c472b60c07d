"""The footfall log format: record declarations (``records``), how a declaration gives packer,
unpacker, schema and decoder (``fields``), Foxglove's schemas (``foxglove``) and the reader
(``reader``, through the ``mcap`` library). The HAL's replay backend and the runtime's recorder
and tools all use this one definition."""
