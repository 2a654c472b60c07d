// Shared by the readers beside it: an MCAP file opened with @mcap/core's McapIndexedReader (the
// TypeScript reader Foxglove uses), its chunks decompressed by @mcap/support's handlers.
const fs = require("fs");
const { McapIndexedReader } = require("@mcap/core");
const { loadDecompressHandlers } = require("@mcap/support");

async function openIndexed(path) {  // -> { reader, close }
  const fd = await fs.promises.open(path, "r");
  const size = (await fd.stat()).size;
  const readable = {
    size: async () => BigInt(size),
    read: async (offset, length) => {
      const buf = Buffer.alloc(Number(length));
      await fd.read(buf, 0, Number(length), Number(offset));
      return new Uint8Array(buf.buffer, buf.byteOffset, buf.byteLength);
    },
  };
  const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers: await loadDecompressHandlers() });
  return { reader, close: () => fd.close() };
}

module.exports = { openIndexed };
