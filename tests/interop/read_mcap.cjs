// Independent MCAP reader (TypeScript @mcap/core, run by node): decode every message of a log.
const fs = require("fs");
const { McapIndexedReader } = require("@mcap/core");
const fzstd = require("fzstd");
async function main() {
  const buf = fs.readFileSync(process.argv[2]);
  const readable = {
    size: async () => BigInt(buf.length),
    read: async (offset, length) => buf.subarray(Number(offset), Number(offset + length)),
  };
  const reader = await McapIndexedReader.Initialize({
    readable,
    decompressHandlers: { zstd: (data, size) => fzstd.decompress(data, new Uint8Array(Number(size))) },
  });
  const counts = {};
  const dec = new TextDecoder();
  for await (const msg of reader.readMessages()) {
    const ch = reader.channelsById.get(msg.channelId);
    JSON.parse(dec.decode(msg.data));
    counts[ch.topic] = (counts[ch.topic] || 0) + 1;
  }
  const schemas = [...reader.schemasById.values()].map((s) => s.name).sort();
  console.log(JSON.stringify({ counts, schemas, channels: reader.channelsById.size }));
}
main().catch((e) => { console.error(String(e)); process.exit(1); });
