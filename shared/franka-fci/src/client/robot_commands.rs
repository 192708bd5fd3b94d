//! The commands a session sends besides Move: the robot's settings (before torque control
//! starts; the robot refuses them during a motion) and error recovery after a reflex.

use super::FciClient;
use crate::FciError;
use crate::wire::{
    AutomaticErrorRecoveryRequest, AutomaticErrorRecoveryResponse, ErrorRecoveryStatus,
    SetCollisionBehaviorRequest, SetCollisionBehaviorResponse, SetLoadRequest, SetLoadResponse,
    SetterStatus,
};

impl FciClient {
    /// libfranka's `Robot::setCollisionBehavior`: when the robot reports contact and when it
    /// stops with a reflex. Waits for the robot's answer.
    pub fn set_collision_behavior(
        &mut self,
        thresholds: &SetCollisionBehaviorRequest,
    ) -> Result<(), FciError> {
        let id = self.send_request(thresholds)?;
        let response: SetCollisionBehaviorResponse =
            self.wait_response(id, self.config.response_timeout)?;
        self.setting_outcome("SetCollisionBehavior", response.status)
    }

    /// libfranka's `Robot::setLoad`: the payload on the flange, which the robot adds to its
    /// gravity compensation. Waits for the robot's answer.
    pub fn set_load(&mut self, load: &SetLoadRequest) -> Result<(), FciError> {
        let id = self.send_request(load)?;
        let response: SetLoadResponse = self.wait_response(id, self.config.response_timeout)?;
        self.setting_outcome("SetLoad", response.status)
    }

    /// libfranka's `Robot::automaticErrorRecovery`: clears a reflex's errors so the robot can
    /// move again. Waits for the robot's answer (the robot passes through its
    /// AutomaticErrorRecovery mode first).
    pub fn automatic_error_recovery(&mut self) -> Result<(), FciError> {
        let id = self.send_error_recovery()?;
        let timeout = self.config.response_timeout;
        let response = self.wait_response::<AutomaticErrorRecoveryResponse>(id, timeout);
        // Answered or not, this request is over: a later one may be sent.
        self.pending_recovery = None;
        self.recovery_outcome(response?.status)
    }

    /// Sends AutomaticErrorRecovery without waiting: a loop that keeps reading states asks
    /// [`Self::poll_error_recovery`] each tick (`receive_state` collects the answer).
    pub fn request_error_recovery(&mut self) -> Result<(), FciError> {
        self.send_error_recovery().map(drop)
    }

    fn send_error_recovery(&mut self) -> Result<u32, FciError> {
        if self.pending_recovery.is_some() {
            return Err(FciError::AlreadyPending {
                command: "AutomaticErrorRecovery",
            });
        }
        let id = self.send_request(&AutomaticErrorRecoveryRequest)?;
        self.pending_recovery = Some(id);
        Ok(id)
    }

    /// The answer to [`Self::request_error_recovery`] once it is there; `None` while it is
    /// not (or when none was requested).
    pub fn poll_error_recovery(&mut self) -> Option<Result<(), FciError>> {
        let id = self.pending_recovery?;
        match self.take_response::<AutomaticErrorRecoveryResponse>(id) {
            Ok(None) => None,
            Ok(Some(response)) => {
                self.pending_recovery = None;
                Some(self.recovery_outcome(response.status))
            }
            Err(e) => {
                self.pending_recovery = None;
                Some(Err(e))
            }
        }
    }

    pub fn is_recovering(&self) -> bool {
        self.pending_recovery.is_some()
    }

    fn setting_outcome(&self, command: &'static str, status: SetterStatus) -> Result<(), FciError> {
        match status {
            SetterStatus::Success => Ok(()),
            status => Err(FciError::SettingRejected {
                command,
                status,
                robot_mode: self.robot_mode,
            }),
        }
    }

    fn recovery_outcome(&self, status: ErrorRecoveryStatus) -> Result<(), FciError> {
        match status {
            ErrorRecoveryStatus::Success => Ok(()),
            status => Err(FciError::ErrorRecoveryRejected {
                status,
                robot_mode: self.robot_mode,
            }),
        }
    }
}
