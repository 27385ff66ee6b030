// A roslibjs client that publishes a forward Twist at 20 Hz until it is killed.
import * as ROSLIB from 'roslib';
const ros = new ROSLIB.Ros({ url: process.argv[2] });
const cmd = new ROSLIB.Topic({ ros, name: '/cmd_vel', messageType: 'geometry_msgs/Twist' });
ros.on('connection', () => {
  console.log('connected');
  setInterval(() => cmd.publish({ linear: { x: 0.3, y: 0, z: 0 }, angular: { x: 0, y: 0, z: 0.2 } }), 50);
});
