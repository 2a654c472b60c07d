// Open an MCAP file with @mcap/core's McapIndexedReader (the TypeScript reader Foxglove uses)
// and print what it finds as JSON: message count per topic, schemas, attachments, metadata.
// Run: NODE_PATH=<dir>/node_modules node tests/js/mcap_read.cjs FILE.mcap
// (<dir>: npm install @mcap/core @mcap/support there; tests/test_run_log.py reads FOOTFALL_NPM_DIR).
const { openIndexed } = require("./open_mcap.cjs");

async function main(path) {
  const { reader, close } = await openIndexed(path);
  const topics = {};
  let messages = 0;
  let minLog = null;
  let maxLog = null;
  for await (const m of reader.readMessages()) {
    const ch = reader.channelsById.get(m.channelId);
    topics[ch.topic] = (topics[ch.topic] || 0) + 1;
    messages += 1;
    if (minLog === null || m.logTime < minLog) minLog = m.logTime;
    if (maxLog === null || m.logTime > maxLog) maxLog = m.logTime;
  }
  const attachments = [];
  for await (const a of reader.readAttachments()) attachments.push({ name: a.name, mediaType: a.mediaType, size: a.data.length });
  const metadata = {};
  for await (const m of reader.readMetadata()) metadata[m.name] = Object.fromEntries(m.metadata);
  const schemas = [...reader.schemasById.values()].map((s) => s.name);
  console.log(JSON.stringify({ messages, topics, schemas, attachments, metadata,
    statistics: reader.statistics ? Number(reader.statistics.messageCount) : null,
    min_log_ns: minLog === null ? null : minLog.toString(), max_log_ns: maxLog === null ? null : maxLog.toString() }));
  await close();
}

main(process.argv[2]).catch((e) => { console.error(String(e && e.message ? e.message : e)); process.exit(1); });
