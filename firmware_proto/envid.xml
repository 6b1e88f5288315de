<?xml version="1.0"?>
<!--
  envid MAVLink dialect: only what common.xml lacks.
  Private message ids: 44000-44099 are reserved for envid (44000-44003 used);
  no dialect shipped with pymavlink uses them (42000+ is taken by icarous).
  Reused from common.xml: HEARTBEAT, STATUSTEXT, ODOMETRY (robot pose),
  GIMBAL_DEVICE_ATTITUDE_STATUS (head pan/tilt), DATA_TRANSMISSION_HANDSHAKE and
  ENCAPSULATED_DATA (camera frames). See PROTOCOL.md for rates, units and senders.
-->
<mavlink>
  <include>common.xml</include>
  <version>3</version>
  <dialect>0</dialect>
  <enums>
    <enum name="ENV_ID_STATE">
      <description>State of environment identification.</description>
      <entry value="0" name="ENV_ID_STATE_UNDEFINED">
        <description>No answer yet: too few landmarks associated with every stored map to decide, or the database is empty (nothing to compare with; a first visit learns the place when exploration ends).</description>
      </entry>
      <entry value="1" name="ENV_ID_STATE_UNKNOWN">
        <description>No stored map is likely enough: most likely a new place, or several stored maps compete.</description>
      </entry>
      <entry value="2" name="ENV_ID_STATE_IDENTIFIED">
        <description>The robot is in the stored environment named in the message.</description>
      </entry>
    </enum>
    <enum name="ENV_ID_FLAGS" bitmask="true">
      <description>Remarks on an identification result.</description>
      <entry value="1" name="ENV_ID_FLAGS_CHANGED">
        <description>The identified environment fits its stored map except for n_changed landmarks (moved or exchanged): the stored map may need an update.</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="44000" name="ENV_IDENTIFICATION">
      <description>Result of environment identification, sent by the agent to the firmware after every identification step (about 1 Hz).</description>
      <field type="uint64_t" name="time_usec" units="us">Robot time (since boot) when the agent sent the result: the stamp of the newest ODOMETRY it had taken in (0 before any). The map it answers is map_time_usec.</field>
      <field type="uint8_t" name="state" enum="ENV_ID_STATE">Identification state.</field>
      <field type="int32_t" name="env_index" invalid="-1">Database id of the best stored environment, -1 if none.</field>
      <field type="float" name="confidence">Confidence in the best environment, in [0, 1].</field>
      <field type="float" name="best_score" invalid="INF">Matching error of the best stored map (INF if none).</field>
      <field type="float" name="second_score" invalid="INF">Matching error of the second-best stored map (INF if none).</field>
      <field type="uint16_t" name="n_matched">Landmarks of the current map associated with the best stored map.</field>
      <field type="uint16_t" name="n_mapped">Landmarks in the current map.</field>
      <field type="uint32_t" name="db_revision">Revision of the environment database the result was computed against.</field>
      <field type="char[32]" name="env_name">Name of the best stored environment, empty if none (UTF-8, truncated to 32 bytes).</field>
      <extensions/>
      <field type="uint8_t" name="flags" enum="ENV_ID_FLAGS" display="bitmask">Remarks on the result (0 from a sender that predates the field).</field>
      <field type="uint16_t" name="n_changed">Landmarks in which the identified environment differs from its stored map (0 unless ENV_ID_FLAGS_CHANGED).</field>
      <field type="uint64_t" name="map_time_usec" units="us">Robot time of the map this result answers: identification runs beside the agent's loop, so the result may be older than time_usec (0 before any odometry, and from a sender that predates the field).</field>
    </message>
    <message id="44001" name="ENV_LANDMARK_OBSERVATION">
      <description>One landmark detected on board (firmware or smart camera), in the robot frame (x forward, y left). Sent at the detector's rate.</description>
      <field type="uint64_t" name="time_usec" units="us">Capture time of the detection (time since boot).</field>
      <field type="float" name="range" units="m">Distance from the robot centre to the landmark.</field>
      <field type="float" name="bearing" units="rad">Direction of the landmark, counter-clockwise from the robot's forward axis.</field>
      <field type="float" name="var_range" units="m^2">Variance of range.</field>
      <field type="float" name="var_bearing" units="rad^2">Variance of bearing.</field>
      <field type="float" name="cov_range_bearing" units="m*rad">Covariance of range and bearing.</field>
      <field type="char[16]" name="id_code">Landmark identity code, e.g. colour letters "RGB" (ASCII).</field>
      <extensions/>
      <field type="char[16]" name="class_code">Landmark class where it differs from id_code (several landmarks look alike), e.g. "Y" (ASCII); empty: the class is id_code (and from a sender that predates the field).</field>
      <field type="float" name="facing" units="rad">Direction the landmark's face points relative to the line of sight: 0 when it faces the robot squarely, counter-clockwise positive (in the robot frame the face points at bearing + pi + facing). NaN: not measured.</field>
      <field type="float" name="var_facing" units="rad^2">Variance of facing. NaN or 0 (as from a sender that predates the field): facing not measured.</field>
    </message>
    <message id="44002" name="ENV_EXPLORATION_STATUS">
      <description>State of the robot's exploration behaviour; finished=1 is the "exploration finished" signal. Sent at 1 Hz and once on every change.</description>
      <field type="uint64_t" name="time_usec" units="us">Time of the status (time since boot).</field>
      <field type="uint8_t" name="finished">1 when exploration has finished, else 0.</field>
      <field type="uint16_t" name="landmarks_seen">Distinct landmarks seen so far by the behaviour.</field>
    </message>
    <message id="44003" name="ENV_FRAME_STAMP">
      <description>Capture time of the camera frame whose DATA_TRANSMISSION_HANDSHAKE follows immediately (image transfer has no time field). Sent once per frame, before the handshake.</description>
      <field type="uint64_t" name="time_usec" units="us">Capture time of the frame (time since boot).</field>
      <field type="uint32_t" name="frame_index">Frame counter of the camera, increments by one per captured frame.</field>
    </message>
  </messages>
</mavlink>
