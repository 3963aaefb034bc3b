// Decodes every amsmc event of an .lcmlog with the generated Java classes (the
// ones lcm-spy uses) and prints one JSON object per event: channel, type and
// every public field, found by reflection so that no field can be skipped.
// Doubles print with Double.toString (shortest exact round trip).
import java.io.IOException;
import java.lang.reflect.Field;
import java.lang.reflect.Modifier;
import lcm.lcm.LCMEncodable;
import lcm.logging.Log;

public class DecodeLog {
  private static String json(Object v) throws IllegalAccessException {
    if (v == null) return "null";
    if (v instanceof String) {
      StringBuilder b = new StringBuilder("\"");
      for (char c : ((String) v).toCharArray()) {
        if (c == '"' || c == '\\') b.append('\\').append(c);
        else if (c < 0x20) b.append(String.format("\\u%04x", (int) c));
        else b.append(c);
      }
      return b.append('"').toString();
    }
    if (v instanceof Double) {
      double d = (Double) v;
      if (Double.isNaN(d)) return "NaN";
      if (Double.isInfinite(d)) return d > 0 ? "Infinity" : "-Infinity";
      return Double.toString(d);
    }
    if (v instanceof double[]) {
      StringBuilder b = new StringBuilder("[");
      double[] a = (double[]) v;
      for (int i = 0; i < a.length; i++) b.append(i > 0 ? ", " : "").append(json(a[i]));
      return b.append(']').toString();
    }
    if (v instanceof byte[]) {
      StringBuilder b = new StringBuilder("[");
      byte[] a = (byte[]) v;
      for (int i = 0; i < a.length; i++) b.append(i > 0 ? ", " : "").append(a[i]);
      return b.append(']').toString();
    }
    if (v instanceof LCMEncodable) return "{" + fields(v) + "}";  // a nested type: auth_t
    return v.toString();
  }

  // Every public instance field of an lcmtype as "name": value pairs.
  private static String fields(Object msg) throws IllegalAccessException {
    StringBuilder b = new StringBuilder();
    for (Field f : msg.getClass().getFields()) {
      if (Modifier.isStatic(f.getModifiers())) continue;
      b.append(b.length() > 0 ? ", " : "").append('"').append(f.getName()).append("\": ").append(json(f.get(msg)));
    }
    return b.toString();
  }

  public static void main(String[] args) throws Exception {
    Log log = new Log(args[0], "r");
    String[] kinds = {"SENSOR", "COMMAND", "STATUS", "HWIO_STATUS", "TRAJECTORY", "REQUEST", "CONFIG"};
    String[] types = {"sensor_t", "command_t", "status_t", "hwio_status_t", "trajectory_t", "request_t", "config_t"};
    while (true) {
      Log.Event ev;
      try {
        ev = log.readNext();
      } catch (IOException end) {
        break;
      }
      String type = null;
      for (int i = 0; i < kinds.length; i++) {
        if (ev.channel.endsWith("AMSMC_" + kinds[i])) type = types[i];
      }
      if (type == null) continue;
      Object msg = Class.forName("amsmc." + type).getConstructor(byte[].class).newInstance((Object) ev.data);
      StringBuilder b = new StringBuilder("{\"channel\": " + json(ev.channel) + ", \"type\": \"" + type + "\"");
      b.append(", ").append(fields(msg));
      System.out.println(b.append('}'));
    }
  }
}
