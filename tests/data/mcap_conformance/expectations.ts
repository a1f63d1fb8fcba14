// Per-file expectations for the conformance inputs, from the generator's own record lists.
import generateTestVariants from "../variants/generateTestVariants.ts";

const out: Record<string, Record<string, number>> = {};
for (const { baseName, name, records } of generateTestVariants()) {
  const count = (type: string) => records.filter((r) => r.type === type).length;
  out[`${baseName}/${name}.mcap`] = {
    messages: count("Message"), channels: count("Channel"), schemas: count("Schema"),
    attachments: count("Attachment"), metadata: count("Metadata"),
  };
}
console.log(JSON.stringify(out, null, 1));
