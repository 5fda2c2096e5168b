<?xml version="1.0"?>
<!-- The EHA bench's MAVLink dialect: common.xml plus the bench's telemetry stream.
     A ground station that loads only common.xml still sees HEARTBEAT, PARAM_*, COMMAND_LONG/ACK
     and STATUSTEXT; it skips EHA_TELEMETRY and EHA_EVENT as unknown messages (MAVLink 2 allows that).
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
    <enum name="EHA_EVENT_CODE">
      <description>What a node reports in EHA_EVENT (protocols/nodeevents.py EventCode, entry by entry).</description>
      <entry value="0" name="EHA_EVENT_CODE_EVENT_APPLIED">
        <description>A scheduled event took effect at its sample (values: target, action, value).</description>
      </entry>
      <entry value="1" name="EHA_EVENT_CODE_EVENT_REFUSED">
        <description>A scheduled event the node could not apply (values: target, action, value; text: why).</description>
      </entry>
      <entry value="2" name="EHA_EVENT_CODE_WATCHDOG_TRIPPED">
        <description>The plant's watchdog zeroed the motor (values: silent_s).</description>
      </entry>
      <entry value="3" name="EHA_EVENT_CODE_WATCHDOG_RECOVERED">
        <description>Valid commands again: the watchdog released the motor.</description>
      </entry>
      <entry value="4" name="EHA_EVENT_CODE_LVDT_TIMEOUT">
        <description>The controller saw no LVDT frame within its timeout (values: timeout_s).</description>
      </entry>
      <entry value="5" name="EHA_EVENT_CODE_DISARMED">
        <description>The controller disarmed (values: reason, as EHA_ControllerStatus.Reason).</description>
      </entry>
      <entry value="6" name="EHA_EVENT_CODE_STALL">
        <description>A bench fault: the plant's loop stalled (values: periods swallowed).</description>
      </entry>
      <entry value="7" name="EHA_EVENT_CODE_STOPPED">
        <description>The node's loop ended (text: why).</description>
      </entry>
      <entry value="8" name="EHA_EVENT_CODE_PARAM_REFUSED">
        <description>A PARAM_SET was refused (values: the value asked; text: why).</description>
      </entry>
      <entry value="9" name="EHA_EVENT_CODE_COMMAND_DONE">
        <description>A COMMAND_LONG was accepted (values: the MAV_CMD).</description>
      </entry>
      <entry value="10" name="EHA_EVENT_CODE_COMMAND_REFUSED">
        <description>A COMMAND_LONG was denied (values: the MAV_CMD; text: why).</description>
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
    <message id="54001" name="EHA_EVENT">
      <description>One thing a node reports as it happens, as data; the same text follows as a STATUSTEXT for people and plain MAVLink tools (a receiver that decodes this message ignores that STATUSTEXT).</description>
      <field type="uint64_t" name="sample">Sample the event happened at (the run's own count); UINT64_MAX: none.</field>
      <field type="uint8_t" name="code" enum="EHA_EVENT_CODE">What happened.</field>
      <field type="float[4]" name="values">The code's fields in its order (protocols/nodeevents.py); NaN: absent.</field>
      <field type="char[50]" name="text">For people: the STATUSTEXT's text.</field>
    </message>
  </messages>
</mavlink>
