// Decode every protobuf message of an MCAP file as Foxglove does: @mcap/core's McapIndexedReader,
// and protobufjs's Root.fromDescriptor on each schema record's FileDescriptorSet. Prints JSON:
// per topic the count decoded and the first message (protobufjs toObject: defaults included,
// int64 as strings, bytes as base64).
// Run: NODE_PATH=<dir>/node_modules node tests/js/mcap_protobuf.cjs FILE.mcap
// (<dir>: npm install @mcap/core @mcap/support protobufjs there; FOOTFALL_NPM_DIR in the tests).
const protobuf = require("protobufjs");
const descriptor = require("protobufjs/ext/descriptor");
const { openIndexed } = require("./open_mcap.cjs");

async function main(path) {
  const { reader, close } = await openIndexed(path);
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
  await close();
}

main(process.argv[2]).catch((e) => { console.error(String(e && e.stack ? e.stack : e)); process.exit(1); });
