<?xml version="1.0"?>
<!-- The EHA bench's MAVLink dialect: common.xml plus the bench's telemetry stream.
     A ground station that loads only common.xml still sees HEARTBEAT, PARAM_*, COMMAND_LONG/ACK
     and STATUSTEXT; it skips EHA_TELEMETRY as an unknown message (MAVLink 2 allows that).
     Regenerate protocols/dialect/eha.py with: python -m protocols.dialect.generate -->
<mavlink>
  <include>common.xml</include>
  <version>1</version>
  <enums>
    <enum name="EHA_TELEMETRY_STREAM">
      <description>Which node a telemetry batch comes from (its columns: protocols/telemetry columns of that node).</description>
      <entry value="0" name="EHA_TELEMETRY_STREAM_PLANT">
        <description>The plant emulator: true state, motor, loop timing.</description>
      </entry>
      <entry value="1" name="EHA_TELEMETRY_STREAM_CONTROLLER">
        <description>The controller: reference, estimate, law internals, loop timing.</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="54000" name="EHA_TELEMETRY">
      <description>A batch of telemetry rows of one stream, off the control bus. Row i has the sample index sample[i] and the values values[i*cols:(i+1)*cols]. No field is an instance field: a receiver keeps one last message per stream type, not one per batch.</description>
      <field type="uint64_t[4]" name="sample">Plant sample index of each row (unwrapped; rows beyond `rows` are 0).</field>
      <field type="uint16_t" name="seq">Batch counter of this stream (wraps at 65535): a gap means lost batches.</field>
      <field type="uint8_t" name="stream" enum="EHA_TELEMETRY_STREAM">The node the rows come from.</field>
      <field type="uint8_t" name="rows">Rows in this batch (at most 4).</field>
      <field type="uint8_t" name="cols">Values per row, the sample index not counted.</field>
      <field type="float[52]" name="values">rows x cols values, row-major (float32).</field>
    </message>
  </messages>
</mavlink>
