// Decode every protobuf message of an MCAP file as Foxglove does: @mcap/core's McapIndexedReader,
// and protobufjs's Root.fromDescriptor on each schema record's FileDescriptorSet. Prints JSON:
// per topic the count decoded and the first message (protobufjs toObject: defaults included,
// int64 as strings, bytes as base64).
// Run: NODE_PATH=<dir>/node_modules node tests/js/mcap_protobuf.cjs FILE.mcap
// (<dir>: npm install @mcap/core @mcap/support protobufjs there; FOOTFALL_NPM_DIR in the tests).
const fs = require("fs");
const protobuf = require("protobufjs");
const descriptor = require("protobufjs/ext/descriptor");
const { McapIndexedReader } = require("@mcap/core");
const { loadDecompressHandlers } = require("@mcap/support");

async function main(path) {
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
  const types = new Map();
  const out = {};
  for await (const m of reader.readMessages()) {
    const ch = reader.channelsById.get(m.channelId);
    if (ch.messageEncoding !== "protobuf") continue;
    let type = types.get(ch.schemaId);
    if (type === undefined) {
      const schema = reader.schemasById.get(ch.schemaId);
      const root = protobuf.Root.fromDescriptor(descriptor.FileDescriptorSet.decode(schema.data));
      type = root.lookupType(schema.name);
      types.set(ch.schemaId, type);
    }
    const msg = type.toObject(type.decode(m.data), { defaults: true, longs: String, bytes: String });
    const t = out[ch.topic] || (out[ch.topic] = { count: 0, first: msg });
    t.count += 1;
  }
  console.log(JSON.stringify(out));
  await fd.close();
}

main(process.argv[2]).catch((e) => { console.error(String(e && e.stack ? e.stack : e)); process.exit(1); });
